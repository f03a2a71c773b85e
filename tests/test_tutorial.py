"""docs/adapters.md, word for word: its files are written and its commands run, in order, in a fresh folder."""

from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

from asscg.cli import run

DOC = Path(__file__).resolve().parents[1] / "docs" / "adapters.md"
BLOCK = re.compile(r"```(\w+)([^\n]*)\n(.*?)```", re.S)


def _blocks():
    for lang, info, body in BLOCK.findall(DOC.read_text()):
        title = re.search(r'title="([^"]+)"', info)
        yield lang, title.group(1) if title else None, body


def _commands(body: str) -> list[str]:
    return [c.strip() for c in body.replace("\\\n", " ").splitlines() if c.strip()]


def test_tutorial_runs_word_for_word(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    ran = 0
    for lang, title, body in _blocks():
        if title:
            (tmp_path / title).write_text(body)
            continue
        if lang != "bash":
            continue
        for command in _commands(body):
            words = shlex.split(command)
            env = {}
            while "=" in words[0]:
                key, value = words.pop(0).split("=", 1)
                env[key] = value
            for key, value in env.items():
                monkeypatch.setenv(key, value)
            assert words[0] == "asscg", command
            assert run(words[1:]) == 0, command
            for key in env:
                monkeypatch.delenv(key)
            ran += 1
    assert ran == 3
    rows = {r["policy"]: r for r in json.loads((tmp_path / "runs/tutorial_eval/results.json").read_text())["rows"]}
    assert rows["always"]["query_rate"] == 1.0 and rows["never"]["query_rate"] == 0.0
    assert rows["every_5"]["query_rate"] == pytest.approx(0.2)
    assert "stale_aware" in capsys.readouterr().out
    gate = {r["policy"] for r in json.loads((tmp_path / "runs/tutorial_gate/results.json").read_text())["rows"]}
    assert {"sft", "sft_grpo", "every_5"} <= gate
    assert "max_age: 10" in (tmp_path / "runs/tutorial_gate/config.yaml").read_text()
    # the trigger rows read signals this adapter does not offer: left out of the table, with the reason recorded
    meta = json.loads((tmp_path / "runs/tutorial_gate/results.json").read_text())["meta"]
    assert set(meta["skipped_rows"]) == {"difficulty", "uncertainty"} and not {"difficulty", "uncertainty"} & gate
    assert "stale_aware does not offer" in meta["skipped_rows"]["difficulty"]


def test_tutorial_bad_option_is_one_line(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for lang, title, body in _blocks():
        if title == "my_planner.py":
            (tmp_path / title).write_text(body)
    code = run(["eval", "--benchmark", "synthetic", "--out", "o", "--learned", "", "--policy", "never",
                "benchmark.adapter=my_planner.py:StaleAwarePlanner", "benchmark.adapter_options.max_age=0",
                "benchmark.options={n_test: 2, n_frames: 10, slow_work: 1}", "executor=serial"])
    err = capsys.readouterr().err
    assert code == 2 and "max_age must be >= 1 frame, got 0" in err and "Traceback" not in err
