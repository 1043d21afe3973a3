# What has been poured into the packets on a herb cell's turntable. Latched on
# /claw_cell/packets; empty packets, for no prescription yet, once the master's /bowl_exchanges
# says this prescription's packets were taken off.
builtin_interfaces/Time stamp
string turntable_id      # turntable_1, _2, ...: a new one for each set of packets put on
string prescription_id
PacketContents[] packets # those that hold anything, by packet index
float64 total_g
