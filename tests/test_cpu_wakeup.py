"""The CPU wake-up latency request (pipeline/cpu_wakeup.py): held while the block lasts, released
after it, and a run goes on (saying so) where it cannot be held."""

import os
import struct

import pytest

from pipeline.cpu_wakeup import PM_QOS_DEVICE, cpu_wakeup_latency


def current_request_us() -> int:
    with open(PM_QOS_DEVICE, "rb") as f:
        return struct.unpack("=i", f.read(4))[0]


@pytest.mark.skipif(not os.access(PM_QOS_DEVICE, os.R_OK | os.W_OK), reason=f"needs {PM_QOS_DEVICE} (root)")
def test_the_request_holds_while_the_block_lasts():
    before = current_request_us()
    with cpu_wakeup_latency(7) as status:
        assert status == f"held at 7 us ({PM_QOS_DEVICE})"
        assert current_request_us() == min(7, before)
    assert current_request_us() == before


def test_no_request_and_an_unavailable_device(tmp_path):
    with cpu_wakeup_latency(None) as status:
        assert status == "not requested"
    missing = tmp_path / "no_such_device"
    with cpu_wakeup_latency(0, str(missing)) as status:
        assert status == f"unavailable ({missing}: No such file or directory)"
    with pytest.raises(ValueError, match="non-negative"), cpu_wakeup_latency(-1):
        pass


def test_the_request_written_is_the_kernels_binary_int(tmp_path):
    device = tmp_path / "device"
    device.write_bytes(b"")
    with cpu_wakeup_latency(25, str(device)):
        pass
    assert struct.unpack("=i", device.read_bytes()) == (25,)
