import numpy as np
import pytest

from asscg.core.actions import QCD, Binary, action_space
from asscg.core.buffer import GuidanceBuffer


def test_action_ids_are_stable():
    assert (QCD.QUERY, QCD.CACHE, QCD.DROP) == (0, 1, 2)
    assert (Binary.FAST, Binary.SLOW) == (0, 1)
    assert action_space("qcd") is QCD
    with pytest.raises(KeyError, match="known"):
        action_space("ternary")


def test_empty_buffer_forces_query_and_refuses_cache():
    buf = GuidanceBuffer(4)
    for proposed in (QCD.CACHE, QCD.DROP):
        res = buf.resolve(proposed, 0)
        assert res.applied == QCD.QUERY and res.reason == "empty_buffer" and res.forced
    with pytest.raises(RuntimeError, match="empty"):
        buf.read(QCD.CACHE)


def test_drop_exposes_null_and_keeps_latent():
    buf = GuidanceBuffer(3)
    buf.write(np.ones(3), 0)
    assert buf.read(QCD.DROP) is None
    np.testing.assert_array_equal(buf.read(QCD.CACHE), np.ones(3))
    np.testing.assert_array_equal(buf.reference(), np.ones(3))


def test_max_reuse_age_forces_refresh():
    buf = GuidanceBuffer(2, max_reuse_age=3)
    buf.write(np.zeros(2) + 1, 10)
    assert buf.resolve(QCD.CACHE, 13).applied == QCD.CACHE
    res = buf.resolve(QCD.CACHE, 14)
    assert res.applied == QCD.QUERY and res.reason == "max_reuse_age"
    assert buf.resolve(QCD.DROP, 14).applied == QCD.DROP  # dropping stale guidance is always allowed
    assert buf.age(14) == 4


def test_bad_latent_is_rejected():
    buf = GuidanceBuffer(2)
    with pytest.raises(ValueError, match="shape"):
        buf.write(np.zeros(3), 0)
    with pytest.raises(ValueError, match="NaN"):
        buf.write(np.array([0.0, np.nan]), 0)
    with pytest.raises(ValueError, match="max_reuse_age"):
        GuidanceBuffer(2, max_reuse_age=-1)
