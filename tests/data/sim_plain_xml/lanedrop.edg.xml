<?xml version='1.0' encoding='UTF-8'?>
<edges>
  <edge id="run_in" from="n_in" to="n0" numLanes="4" speed="30" width="3.66" spreadType="right" priority="10" />
  <edge id="upstream" from="n0" to="n1" numLanes="4" speed="30" width="3.66" spreadType="right" priority="10" />
  <edge id="downstream" from="n1" to="n2" numLanes="3" speed="30" width="3.66" spreadType="right" priority="10" />
</edges>