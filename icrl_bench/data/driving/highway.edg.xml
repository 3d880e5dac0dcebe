<?xml version="1.0" encoding="UTF-8"?>
<edges>
    <edge id="lower" from="lower_start" to="lower_end" numLanes="3" speed="70.00" width="3.75" spreadType="center"/>
    <edge id="upper" from="upper_start" to="upper_end" numLanes="3" speed="70.00" width="3.75" spreadType="center"/>
</edges>
