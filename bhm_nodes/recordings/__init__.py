"""Recordings from autopilot flight logs (PX4 ULog, ArduPilot DataFlash), without ROS.

`bhm_nodes.recordings.recording.read_recording` dispatches here when a file's first bytes are a flight log's, so
every tool that reads recordings reads logs too.
"""
from bhm_nodes.recordings.flight_logs import (
    DATAFLASH_MAGIC, LOG_FORMATS, ULOG_MAGIC, ULOG_TOPIC, detect_log_format, read_dataflash,
    read_flight_log, read_ulog)

__all__ = ['DATAFLASH_MAGIC', 'LOG_FORMATS', 'ULOG_MAGIC', 'ULOG_TOPIC', 'detect_log_format',
           'read_dataflash', 'read_flight_log', 'read_ulog']
