"""The fragment wire format's constants (no numpy: the channel schema checks the MTU against the
header size at config load). The layout itself is documented in :mod:`v2vlc_core.channel.packet`."""

import struct

MAGIC = b"VF"
VERSION = 1
HEAD = struct.Struct("<2sBBIHHIIH")  # everything but the crc
CRC = struct.Struct("<I")
HEADER_SIZE = HEAD.size + CRC.size  # 26
MAX_FRAGMENTS = 0xFFFF
FLAG_LAST = 0x01   # flags bit: the final datagram the sender sends of its message
DEFAULT_MTU = 1200  # bytes per fragment incl. header; below common 1500-byte Ethernet/802.11 MTUs
MTU_MAX = 65535   # the fragment header's payload_len is 16 bits: a larger mtu could not be sent whole
