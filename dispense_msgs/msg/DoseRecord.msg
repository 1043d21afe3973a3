# One weighed dose: the audit record. Published on /dose_records, kept in the ledger.
uint8 OUTCOME_OK=0
uint8 OUTCOME_OUT_OF_TOLERANCE=1
uint8 OUTCOME_FAILED=2
uint8 OUTCOME_CANCELLED=3

string dose_id           # "<prescription_id>/<item>/<packet>/<part>"
string prescription_id
uint32 item_index
uint32 packet_index
string medicine
string container         # gallipot "shelf_1/slot_3" or drawer "drawer_2"
string container_tag     # identity tag read before dispensing
string lot               # stock lot that filled the container
string device            # namespace of the device that dispensed it, e.g. /shelf_1 or /claw_cell
float64 target_g
float64 measured_g       # the device's own load cell
float64 tolerance_g
bool within_tolerance
uint32 grasps            # claw cell
float64 discharge_time_s # simulated or real device seconds spent feeding
float64 fine_from_s      # seconds into the feeding when the coarse/fine controller last went to
                         # its fine feed; 0: none (constant speed, the claw)
float64 device_time_s    # device seconds for the whole dose
builtin_interfaces/Time start
builtin_interfaces/Time end
uint8 outcome
uint16 error_code        # dispense_common.errors code, 0 when none
string error_text
