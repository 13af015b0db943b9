<?xml version='1.0' encoding='UTF-8'?>
<connections>
  <connection from="run_in" to="upstream" fromLane="3" toLane="3" />
  <connection from="run_in" to="upstream" fromLane="2" toLane="2" />
  <connection from="run_in" to="upstream" fromLane="1" toLane="1" />
  <connection from="run_in" to="upstream" fromLane="0" toLane="0" />
  <connection from="upstream" to="acceleration" fromLane="3" toLane="4" />
  <connection from="upstream" to="acceleration" fromLane="2" toLane="3" />
  <connection from="upstream" to="acceleration" fromLane="1" toLane="2" />
  <connection from="upstream" to="acceleration" fromLane="0" toLane="1" />
  <connection from="acceleration" to="downstream" fromLane="4" toLane="3" />
  <connection from="acceleration" to="downstream" fromLane="3" toLane="2" />
  <connection from="acceleration" to="downstream" fromLane="2" toLane="1" />
  <connection from="acceleration" to="downstream" fromLane="1" toLane="0" />
  <connection from="ramp" to="acceleration" fromLane="0" toLane="0" />
</connections>