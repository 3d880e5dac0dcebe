<?xml version="1.0" encoding="UTF-8"?>

<!-- generated on 2026-12-15T09:34:00.798483+00:00 by Eclipse SUMO netconvert 1.28.0
<netconvertConfiguration xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/netconvertConfiguration.xsd">

    <input>
        <node-files value="highway.nod.xml"/>
        <edge-files value="highway.edg.xml"/>
    </input>

    <output>
        <output-file value="highway.net.xml"/>
    </output>

    <processing>
        <offset.disable-normalization value="true"/>
    </processing>

    <junctions>
        <no-turnarounds value="true"/>
    </junctions>

</netconvertConfiguration>
-->

<net version="1.20" junctionCornerDetail="5" limitTurnSpeed="5.50" xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://sumo.dlr.de/xsd/net_file.xsd">

    <location netOffset="0.00,0.00" convBoundary="-600.00,-27.12,1020.00,-13.62" origBoundary="-600.00,-27.12,1020.00,-13.62" projParameter="!"/>

    <edge id="lower" from="lower_start" to="lower_end" priority="-1" spreadType="center">
        <lane id="lower_0" index="0" speed="70.00" length="1200.00" width="3.75" shape="-600.00,-30.87 600.00,-30.87"/>
        <lane id="lower_1" index="1" speed="70.00" length="1200.00" width="3.75" shape="-600.00,-27.12 600.00,-27.12"/>
        <lane id="lower_2" index="2" speed="70.00" length="1200.00" width="3.75" shape="-600.00,-23.37 600.00,-23.37"/>
    </edge>
    <edge id="upper" from="upper_start" to="upper_end" priority="-1" spreadType="center">
        <lane id="upper_0" index="0" speed="70.00" length="1200.00" width="3.75" shape="1020.00,-9.87 -180.00,-9.87"/>
        <lane id="upper_1" index="1" speed="70.00" length="1200.00" width="3.75" shape="1020.00,-13.62 -180.00,-13.62"/>
        <lane id="upper_2" index="2" speed="70.00" length="1200.00" width="3.75" shape="1020.00,-17.37 -180.00,-17.37"/>
    </edge>

    <junction id="lower_end" type="dead_end" x="600.00" y="-27.12" incLanes="lower_0 lower_1 lower_2" intLanes="" shape="600.00,-32.75 600.00,-21.50"/>
    <junction id="lower_start" type="dead_end" x="-600.00" y="-27.12" incLanes="" intLanes="" shape="-600.00,-21.50 -600.00,-32.75"/>
    <junction id="upper_end" type="dead_end" x="-180.00" y="-13.62" incLanes="upper_0 upper_1 upper_2" intLanes="" shape="-180.00,-7.99 -180.00,-19.24"/>
    <junction id="upper_start" type="dead_end" x="1020.00" y="-13.62" incLanes="" intLanes="" shape="1020.00,-19.24 1020.00,-7.99"/>

</net>
