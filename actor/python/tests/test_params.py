"""Parameter snapshots as the learner sends them: f32, or bfloat16 (half the bytes)."""

import numpy as np
import pytest

from hec_gym.client import params_of
from hec_gym.proto import hec_pb2 as pb


def test_bf16_parameters_read_as_the_upper_half_of_each_f32():
    xs = np.array([0.0, -1.5, 3.140625, 1e-3, -7e5], dtype=np.float32)
    halves = (xs.view(np.uint32) >> 16).astype("<u2")  # these values are exact in bfloat16 or truncated
    msg = pb.ParamSet(version=7, nets=[pb.NamedParams(name="q", params_bf16=halves.tobytes())])
    version, nets = params_of(msg)
    assert version == 7
    assert nets["q"].dtype == np.float32
    np.testing.assert_allclose(nets["q"], xs, rtol=1 / 128)
    assert nets["q"][2] == np.float32(3.140625)


def test_f32_parameters_still_read_and_bad_fields_are_refused():
    xs = np.arange(4, dtype="<f4")
    _, nets = params_of(pb.ParamSet(version=1, nets=[pb.NamedParams(name="q", params=xs.tobytes())]))
    np.testing.assert_array_equal(nets["q"], xs)
    with pytest.raises(ValueError, match="both"):
        params_of(pb.ParamSet(nets=[pb.NamedParams(name="q", params=b"\0" * 4, params_bf16=b"\0" * 2)]))
    with pytest.raises(ValueError, match="bfloat16"):
        params_of(pb.ParamSet(nets=[pb.NamedParams(name="q", params_bf16=b"\0" * 3)]))
