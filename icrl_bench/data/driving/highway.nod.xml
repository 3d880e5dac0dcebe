<?xml version="1.0" encoding="UTF-8"?>
<nodes>
    <node id="lower_start" x="-600.00" y="-27.125"/>
    <node id="lower_end" x="600.00" y="-27.125"/>
    <node id="upper_start" x="1020.00" y="-13.625"/>
    <node id="upper_end" x="-180.00" y="-13.625"/>
</nodes>
