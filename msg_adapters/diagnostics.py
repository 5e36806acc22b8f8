"""diagnostic_msgs/DiagnosticArray of the predictor's status."""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .time import ns_to_stamp

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR


def status_array(stamp_ns: int, name: str, level: bytes, message: str, values: dict,
                 hardware_id: str = "recog_ros") -> DiagnosticArray:
    """One DiagnosticStatus (``values`` as key/value strings) in a DiagnosticArray."""
    status = DiagnosticStatus(name=name, hardware_id=hardware_id, level=level, message=message)
    status.values = [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
    msg = DiagnosticArray(status=[status])
    msg.header.stamp = ns_to_stamp(stamp_ns)
    return msg
