# One move of a container's book stock, as the formulary keeps it: a dose weighed from it, a
# refill, a discard, an operator's count, a reassignment or a retirement.
builtin_interfaces/Time stamp
string kind            # dispense, refill, discard, count, reassign or retire
float64 change_g       # + into the book, - out of it; 0 for a reassignment (stock_g is what the cell file set)
float64 stock_g        # the book's stock after the move
string lot             # the lots the container held (a refill: the lot poured in)
string expires         # YYYY-MM-DD, "" where none was recorded
string operator_id     # who made it ("" for a dose)
string dose_id         # a dispense: the dose that weighed it ("<dose id>/empty": found empty)
string reason          # a count: why
