"""Data in and out: flight logs, PX4 ULog, bench logs."""
