# An operator confirmed that a finished prescription's bowl was taken off a powder cell's lift
# and a clean one put in its place (a herb cell: its packets off the turntable). Published by
# the master on /bowl_exchanges (latched) once the ledger holds it; a lift whose bowl held that
# prescription shows a clean bowl from then on. A master that starts publishes each cell's
# latest exchange from the ledger again (stamp: when it was published).
builtin_interfaces/Time stamp
string cell
string prescription_id
string operator_id
