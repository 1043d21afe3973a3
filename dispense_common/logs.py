"""Logging at a severity chosen at run time, through a logger handed in (rclpy's, or none)."""


def log_at(logger, level: str, text: str) -> None:
    """Log `text` as "error" or "warning" (anything else) on `logger`, if there is one. Each
    severity has its own call site: an rclpy logger refuses a call site whose severity changes
    ("Logger severity cannot be changed between calls"), which `getattr(logger, level)(text)`
    would be for all of them, and the dose that logged would fail with it."""
    if logger is None:
        return
    if level == "error":
        logger.error(text)
    else:
        logger.warning(text)
