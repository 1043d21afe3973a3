# Stock of one container.
string container     # shelf_1/slot_3 or drawer_2
string kind          # gallipot or drawer
string medicine_code
string medicine
string tag
string lot
string expires       # earliest expiry date (YYYY-MM-DD) of the lots it holds; "" if none recorded
bool expired         # past that date: nothing is dispensed from it
float64 grams
float64 low_threshold_g
bool low
