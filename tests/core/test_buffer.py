import numpy as np
import pytest

from asscg.core.actions import BINARY_SPACE, QCD, QCD_SPACE, ActionSpace, Binary, action_space
from asscg.core.buffer import GuidanceBuffer
from asscg.core.protocols import ContractError, Guidance


def g(values, payload=None, intent=""):
    return Guidance(np.asarray(values, np.float32), intent=intent, payload=payload)


def test_action_ids_are_stable():
    assert (QCD.QUERY, QCD.CACHE, QCD.DROP) == (0, 1, 2)
    assert (Binary.FAST, Binary.SLOW) == (0, 1)
    assert action_space("qcd") is QCD_SPACE and action_space("binary") is BINARY_SPACE
    assert QCD_SPACE.members == ("QUERY", "CACHE", "DROP") and QCD_SPACE.costly == QCD.QUERY
    assert QCD_SPACE.null == QCD.DROP and QCD_SPACE.uses_buffer
    assert BINARY_SPACE.costly == Binary.SLOW and BINARY_SPACE.null == Binary.FAST and not BINARY_SPACE.uses_buffer
    with pytest.raises(KeyError, match="known"):
        action_space("ternary")


def test_action_space_validates_itself():
    with pytest.raises(ValueError, match="costly=5"):
        ActionSpace("x", ("A", "B"), costly=5, null=0)
    with pytest.raises(ValueError, match="must differ"):
        ActionSpace("x", ("A", "B"), costly=0, null=0)
    with pytest.raises(ValueError, match="not an action of the 'qcd' space"):
        QCD_SPACE.check(3, where="gate proposal")


def test_empty_buffer_first_frame_rule():
    buf = GuidanceBuffer(4)
    res = buf.resolve(QCD.CACHE, 0)  # nothing to reuse: a query
    assert res.applied == QCD.QUERY and res.reason == "empty_buffer" and res.forced
    res = buf.resolve(QCD.DROP, 0)  # dropping needs no buffer: no slow call at all (the paper's All-Drop)
    assert res.applied == QCD.DROP and not res.forced
    with pytest.raises(RuntimeError, match="empty"):
        buf.read(QCD.CACHE, 0)
    assert buf.view(0) is None


def test_buffer_keeps_the_guidance_identity():
    buf = GuidanceBuffer(3)
    decision = object()
    buf.write(g(np.ones(3), payload=decision, intent="keep lane"), 4)
    assert buf.read(QCD.DROP, 6) is None
    seen = buf.read(QCD.CACHE, 6)
    assert seen.payload is decision and seen.intent == "keep lane"
    assert (seen.issued_at, seen.age, seen.fresh) == (4, 2, False)
    np.testing.assert_array_equal(seen.latent, np.ones(3))
    np.testing.assert_array_equal(buf.reference(), np.ones(3))


def test_max_reuse_age_forces_refresh():
    buf = GuidanceBuffer(2, max_reuse_age=3)
    buf.write(g(np.zeros(2) + 1), 10)
    assert buf.resolve(QCD.CACHE, 13).applied == QCD.CACHE
    res = buf.resolve(QCD.CACHE, 14)
    assert res.applied == QCD.QUERY and res.reason == "max_reuse_age"
    assert buf.resolve(QCD.DROP, 14).applied == QCD.DROP  # dropping stale guidance is always allowed
    assert buf.age(14) == 4
    assert buf.fallback(13) == QCD.CACHE and buf.fallback(14) == QCD.DROP


def test_binary_space_keeps_guidance_for_its_frame_only():
    buf = GuidanceBuffer(0, space=BINARY_SPACE)
    buf.write(g(np.zeros(0), payload="slow trajectory"), 0)
    assert buf.read(Binary.SLOW, 0).payload == "slow trajectory"
    assert buf.read(Binary.FAST, 0) is None and buf.view(1) is None
    assert buf.fallback(0) == Binary.FAST and buf.reference().shape == (0,)


def test_bad_latent_is_rejected():
    buf = GuidanceBuffer(2)
    with pytest.raises(ValueError, match="shape"):
        buf.write(g(np.zeros(3)), 0)
    with pytest.raises(ContractError, match="NaN"):
        g(np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="max_reuse_age"):
        GuidanceBuffer(2, max_reuse_age=-1)
