"""The built-in slow model is declared by the suite (``SuiteFactory.slow_model``), not known to the core."""

import pytest

from asscg.adapters.nuplan_like.paths import DRIVING_LM_DIR, DRIVING_LM_NAME
from asscg.cli import run
from asscg.core.protocols import ContractError
from asscg.core.suite import builtin_slow_model


def test_nuplan_like_declares_the_driving_lm_and_it_is_the_default():
    assert builtin_slow_model("nuplan_like") == (DRIVING_LM_DIR, DRIVING_LM_NAME)
    assert builtin_slow_model() == (DRIVING_LM_DIR, DRIVING_LM_NAME)  # the one suite that declares one
    assert (DRIVING_LM_DIR / "config.json").is_file()


def test_a_suite_without_one_is_a_clear_error_naming_those_that_have_one():
    with pytest.raises(ContractError, match=r"'synthetic' declares no built-in slow model.*nuplan_like"):
        builtin_slow_model("synthetic")


def test_serve_slow_refuses_a_suite_without_a_built_in_model(capsys):
    pytest.importorskip("uvicorn")  # without the llm extra serve-slow stops earlier, naming the extra
    assert run(["serve-slow", "--benchmark", "synthetic", "--port", "1"]) == 2
    assert "declares no built-in slow model" in capsys.readouterr().err
