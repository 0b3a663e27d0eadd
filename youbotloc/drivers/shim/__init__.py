"""The remote shim: base/arm samples from the youBot PC to the Jetson over authenticated UDP.

The base (and arm) are wired to the youBot's own PC; ``youbotloc shim`` runs there
(:class:`ShimServer`, :mod:`.server`), reads them with any base/arm plugin and streams stamped
samples to every verified subscriber. On the Jetson the ``shim`` base and arm plugins
(:class:`ShimBase`, :class:`ShimArm`, :mod:`.client`) subscribe and receive. Samples keep the
youBot PC's own stamps on clock ``"remote"``; the timesync model corrects them (the shim also
answers NTP for that). The wire format, keys, cookies and the replay window are in
:mod:`.protocol`; the threat model is in docs/base.md.
"""

from youbotloc.drivers.shim.client import LinkStats, ShimArm, ShimBase, ShimConfig, ShimLink
from youbotloc.drivers.shim.protocol import (
    DEFAULT_PORT,
    KEYGEN_HINT,
    LIMITS,
    MAGIC,
    NO_KEY,
    VERSION,
    CookieJar,
    Packet,
    PacketError,
    PacketType,
    ReplayWindow,
    decode_arm,
    decode_arm_cmd,
    decode_base,
    decode_hello,
    decode_packet,
    decode_twist,
    encode_arm,
    encode_arm_cmd,
    encode_base,
    encode_hello,
    encode_packet,
    encode_twist,
    load_key,
    printable,
    write_key,
)
from youbotloc.drivers.shim.server import ServerStats, ShimServer
from youbotloc.udp import is_loopback

__all__ = [
    "DEFAULT_PORT", "KEYGEN_HINT", "LIMITS", "MAGIC", "NO_KEY", "VERSION", "CookieJar",
    "LinkStats", "Packet", "PacketError", "PacketType", "ReplayWindow", "ServerStats",
    "ShimArm", "ShimBase", "ShimConfig", "ShimLink", "ShimServer", "decode_arm",
    "decode_arm_cmd", "decode_base", "decode_hello", "decode_packet", "decode_twist",
    "encode_arm", "encode_arm_cmd", "encode_base", "encode_hello", "encode_packet",
    "encode_twist", "is_loopback", "load_key", "printable", "write_key",
]
