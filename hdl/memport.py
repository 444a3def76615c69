"""The shared memory port: request/response streams between a block and a memory.

Every akcel block that reads or writes external memory (the accumulation buffer, and
later textures, depth and colour in the accelerator top) has one
:class:`MemPortSignature` member. From the block's side (the initiator):

- ``read_req``  (out): ``{addr}``, one word address per read;
- ``read_resp`` (in):  ``{data}``, the word read, **strictly in request order**;
- ``write_req`` (out): ``{addr, data, mask}``, ``mask`` one bit per byte of ``data``
  (bit ``i`` set: byte ``i`` is written).

Reads and writes travel on separate channels so that a read-modify-write client can
move one read and one write per clock. Ordering contract of the memory: a request is
*accepted* on the clock edge where its stream transfers; a read accepted on a later edge
than a write to the same word returns that write's data. (Requests accepted on the same
edge: the write is applied first. Clients that need ordering within one edge must not
rely on it; the accumulation blender never does.) The converse is not promised: a read
accepted on an earlier edge than a write to the same word may return either data (a
client that needs the old data waits for the read's response before it writes, as every
read-modify-write does). Writes to a word are applied in acceptance order. Writes have
no response.

The memory may take any number of cycles to accept a request (``ready`` low) and to
answer a read (latency), and may be told to wait for a response (``read_resp.ready``
low); the simulator's model of it is :class:`sim.memory.MemoryModel`.
"""

from __future__ import annotations

from amaranth.lib import data, stream, wiring
from amaranth.lib.wiring import In, Out


def read_request_layout(addr_width: int) -> data.StructLayout:
    return data.StructLayout({"addr": addr_width})


def read_response_layout(data_width: int) -> data.StructLayout:
    return data.StructLayout({"data": data_width})


def write_request_layout(addr_width: int, data_width: int) -> data.StructLayout:
    return data.StructLayout({"addr": addr_width, "data": data_width, "mask": data_width // 8})


class MemPortSignature(wiring.Signature):
    """A memory port seen from the initiator: ``addr_width``-bit word addresses,
    ``data_width``-bit words (a multiple of 8). The memory side is ``.flip()``."""

    def __init__(self, addr_width: int, data_width: int):
        if addr_width < 1 or data_width < 8 or data_width % 8:
            raise ValueError(
                f"memory port: addr_width {addr_width} must be >= 1 and data_width "
                f"{data_width} a multiple of 8"
            )
        self.addr_width = addr_width
        self.data_width = data_width
        super().__init__(
            {
                "read_req": Out(stream.Signature(read_request_layout(addr_width))),
                "read_resp": In(stream.Signature(read_response_layout(data_width))),
                "write_req": Out(stream.Signature(write_request_layout(addr_width, data_width))),
            }
        )

    def __eq__(self, other):
        return (
            isinstance(other, MemPortSignature)
            and other.addr_width == self.addr_width
            and other.data_width == self.data_width
        )

    def __hash__(self):
        return hash((MemPortSignature, self.addr_width, self.data_width))

    def __repr__(self):
        return f"MemPortSignature({self.addr_width}, {self.data_width})"
