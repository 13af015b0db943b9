<?xml version='1.0' encoding='UTF-8'?>
<nodes>
  <node id="n_in" x="-250" y="0" type="priority" />
  <node id="n0" x="0" y="0" type="priority" />
  <node id="n1" x="1400" y="0" type="priority" />
  <node id="n2" x="2000" y="0" type="priority" />
</nodes>