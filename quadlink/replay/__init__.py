"""quadlink replay: reading, measuring, drawing and re-running flight logs."""
