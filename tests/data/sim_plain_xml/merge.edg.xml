<?xml version='1.0' encoding='UTF-8'?>
<edges>
  <edge id="run_in" from="n_in" to="n0" numLanes="4" speed="30" width="3.66" spreadType="right" priority="10" />
  <edge id="upstream" from="n0" to="n1" numLanes="4" speed="30" width="3.66" spreadType="right" priority="10" />
  <edge id="acceleration" from="n1" to="n2" numLanes="5" speed="30" width="3.66" spreadType="right" priority="10" />
  <edge id="downstream" from="n2" to="n3" numLanes="4" speed="30" width="3.66" spreadType="right" priority="10" />
  <edge id="ramp" from="n_ramp" to="n1" numLanes="1" speed="25" width="3.66" spreadType="right" priority="5" shape="380,-62 700,-14.64 800,-14.64" />
</edges>