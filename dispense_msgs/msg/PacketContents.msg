# What has been poured into one packet on a herb cell's turntable (one of Packets.msg).
uint32 packet_index
string[] dose_ids
string[] medicines
float64[] grams          # measured on the claw cell's weighing pan
float64 total_g
