"""Wall times as the cell's messages and tables show them to people: local time, to the minute."""
import time


def minute(t: float) -> str:
    """'2026-12-24 16:57' for seconds since the epoch `t`."""
    return time.strftime("%Y-%m-%d %H:%M", time.localtime(t))
