"""Report helpers: the fixed-schedule Pareto front, collapse detection, table marks and the plot's labels."""

import math

import pytest

from asscg.core.protocols import ScoreBreakdown
from asscg.core.records import EpisodeRecord, FrameRecord
from asscg.core.report import (
    aggregate,
    collapsed_action,
    collapsed_seeds,
    fixed_front_rows,
    flag_collapse,
    is_fixed_schedule,
    abbreviations,
    markdown_table,
    pareto_front,
    plot_score_vs_compute,
    print_results,
    score_vs_compute_figure,
)


def _episode(scene: str, train_seed: int, score: float, actions: list[int]) -> EpisodeRecord:
    frames = [FrameRecord(frame=t, proposed=a, action=a) for t, a in enumerate(actions)]
    return EpisodeRecord(f"{scene}/sft/0", scene, "calm", "val", "sft", 0, 0, frames,
                         ScoreBreakdown(score, {"progress": score / 100}), meta={"train_seed": train_seed})


def test_learned_row_keeps_each_seeds_score_and_query_rate():
    # QUERY = 0, CACHE = 1; seed 0 queries half its frames, seed 1 a quarter; the forced frame -1 is not counted
    eps = [_episode("a", 0, 80.0, [0, 1, 0, 1]), _episode("b", 0, 60.0, [0, 1, 0, 1]),
           _episode("a", 1, 40.0, [0, 1, 1, 1, -1]), _episode("b", 1, 20.0, [0, 1, 1, 1])]
    row = aggregate("sft", eps, ("QUERY", "CACHE", "DROP"), costly=0, learned=True)
    assert row["seeds"] == [0, 1]
    assert row["seed_scores"] == [70.0, 30.0]
    assert row["seed_query_rates"] == [0.5, 0.25]
    assert row["score"] == 50.0 and row["score_std"] == 20.0
    assert row["query_rate"] == 3 / 8


def test_per_type_action_ratio_and_share_of_episodes_that_use_an_action():
    calm = [_episode("a", 0, 80.0, [0, 1, 2, 2]), _episode("b", 0, 60.0, [0, 1, 1, 1])]
    busy = _episode("c", 0, 50.0, [0, 0, 0, 1])
    busy.scenario_type = "busy"
    row = aggregate("sft", [*calm, busy], ("QUERY", "CACHE", "DROP"), costly=0, learned=True)
    assert row["per_type_action_ratio"] == {"busy": {"QUERY": 0.75, "CACHE": 0.25, "DROP": 0.0},
                                            "calm": {"QUERY": 0.25, "CACHE": 0.5, "DROP": 0.25}}
    assert row["episode_share_with_action"] == {"QUERY": 1.0, "CACHE": 1.0, "DROP": pytest.approx(1 / 3)}


def test_pareto_front_is_the_upper_left_envelope():
    points = [(100.0, 78.6), (0.0, 50.0), (34.0, 80.1), (20.0, 76.2), (10.0, 65.2), (5.0, 40.0),
              (50.0, 80.1), (34.0, 79.0), (2.0, 50.0), (20.0, 76.2)]
    # (5, 40) and (2, 50) cost more than never for no more score; (34, 79) loses to (34, 80.1) at equal cost;
    # (50, 80.1) ties every_3's score at a higher cost; always scores below every_3; the duplicate counts once.
    assert pareto_front(points) == [(0.0, 50.0), (10.0, 65.2), (20.0, 76.2), (34.0, 80.1)]


def test_pareto_front_edge_cases():
    assert pareto_front([]) == []
    assert pareto_front([(3.0, 1.0)]) == [(3.0, 1.0)]
    assert pareto_front([(1.0, math.nan), (2.0, 5.0), (math.inf, 9.0)]) == [(2.0, 5.0)]
    # strictly better with every extra unit of cost: all on the front, sorted by cost
    assert pareto_front([(3.0, 3.0), (1.0, 1.0), (2.0, 2.0)]) == [(1.0, 1.0), (2.0, 2.0), (3.0, 3.0)]
    # one point better and cheaper than all others
    assert pareto_front([(5.0, 1.0), (0.0, 9.0), (9.0, 8.0)]) == [(0.0, 9.0)]


def _row(policy, score, q, **kw):
    ratio = kw.pop("ratio", {"QUERY": q, "CACHE": 1 - q, "DROP": 0.0})
    return {"policy": policy, "score": score, "query_rate": q, "action_ratio": ratio, "components": {},
            "avg_query_interval": None if q == 0 else 1 / q, "latency_ms_per_frame": 1.0, "per_type": {}, **kw}


ROWS = [
    _row("always", 77.4, 1.0), _row("every_3", 79.4, 0.34), _row("every_5", 75.2, 0.2),
    _row("every_10", 66.0, 0.1), _row("never", 50.0, 0.0, ratio={"QUERY": 0.0, "CACHE": 0.0, "DROP": 1.0}),
    _row("random_matched", 78.3, 0.4), _row("first_then_cache", 40.0, 0.01),
    _row("sft", 78.3, 0.88, learned=True), _row("sft_ppo", 77.4, 1.0, learned=True),
    _row("sft_grpo", 82.0, 0.42, learned=True, score_std=0.5), _row("optimum", 91.8, 0.3, privileged=True),
]


def test_fixed_front_rows_take_only_fixed_schedules():
    assert [r["policy"] for r in fixed_front_rows(ROWS)] == ["never", "every_10", "every_5", "every_3"]
    assert is_fixed_schedule("run_a:every_3") and is_fixed_schedule("always")
    assert not is_fixed_schedule("random_matched") and not is_fixed_schedule("every_x")


def test_collapse_is_one_action_on_nearly_every_frame():
    assert collapsed_action(_row("g", 1.0, 1.0)) == ("QUERY", 1.0)
    assert collapsed_action(_row("g", 1.0, 0.995)) == ("QUERY", 0.995)
    assert collapsed_action(_row("g", 1.0, 0.98)) is None
    assert collapsed_action(_row("g", 1.0, 0.0, ratio={"QUERY": 0.0, "CACHE": 0.0, "DROP": 1.0})) == ("DROP", 1.0)


def test_collapse_is_flagged_in_the_row_and_logged(caplog):
    row = _row("sft_ppo", 77.4, 1.0, learned=True)
    with caplog.at_level("WARNING", logger="asscg"):
        assert flag_collapse(row, "test") == "QUERY"
    assert row["collapsed"] == "QUERY"
    assert "sft_ppo on test has collapsed to one action: QUERY on 100.0 % of frames" in caplog.text
    ok = _row("sft_grpo", 82.0, 0.42, learned=True)
    assert flag_collapse(ok) is None and ok["collapsed"] is None


def test_a_collapsed_seed_is_flagged_though_the_pooled_row_looks_like_a_gate(caplog):
    # QUERY = 0, CACHE = 1, DROP = 2: seed 0 gates, seed 1 never queries, seed 2 always does
    eps = [_episode("a", 0, 80.0, [0, 1, 1, 0]), _episode("a", 1, 50.0, [0, 2, 2, 2]),
           _episode("a", 2, 77.0, [0, 0, 0, 0])]
    eps[1].frames[0].action = -1  # frame 0 forced: no decision, not counted
    row = aggregate("sft_ppo", eps, ("QUERY", "CACHE", "DROP"), costly=0, learned=True)
    assert collapsed_action(row) is None
    assert collapsed_seeds(row) == {1: ("DROP", 1.0), 2: ("QUERY", 1.0)}
    with caplog.at_level("WARNING", logger="asscg"):
        assert flag_collapse(row, "test") is None
    assert row["collapsed_seeds"] == {"1": "DROP", "2": "QUERY"}
    assert "sft_ppo on test: seed 1 100 % DROP, seed 2 100 % QUERY collapsed to one action" in caplog.text
    md = markdown_table({"benchmark": "b", "split": "test", "rows": [row], "meta": {}})
    assert "COLLAPSED: seed 1 100 % DROP, seed 2 100 % QUERY" in md
    healthy = aggregate("sft_grpo", eps[:1], ("QUERY", "CACHE", "DROP"), costly=0, learned=True)
    assert collapsed_seeds(healthy) == {} and flag_collapse(healthy) is None and healthy["collapsed_seeds"] == {}


def test_table_marks_best_privileged_and_collapse():
    md = markdown_table({"benchmark": "b", "split": "test", "rows": ROWS,
                         "meta": {"note": "The full preset reaches 87.85."}})
    lines = {line.split(" | ")[0].lstrip("| "): line for line in md.splitlines() if line.startswith("| ")}
    assert "**82.00 ± 0.50**" in lines["sft_grpo"] and lines["sft_grpo"].rstrip(" |").endswith("best")
    assert "privileged" in lines["optimum (privileged)"] and "best" not in lines["optimum (privileged)"]
    assert "COLLAPSED: 100 % QUERY" in lines["sft_ppo"]
    assert "COLLAPSED" not in lines["always"] and "COLLAPSED" not in lines["sft"]
    assert md.splitlines()[-1] == "The full preset reaches 87.85."


NUPLAN_COMPONENTS = ("no_ego_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                     "ego_is_making_progress", "ego_progress_along_expert_route", "time_to_collision_within_bound",
                     "speed_limit_compliance", "ego_is_comfortable", "red_light_compliance", "background_collisions")


def _render(results, width=100, per_type=True) -> str:
    import io

    buf = io.StringIO()
    print_results(results, per_type=per_type, width=width, file=buf)
    return buf.getvalue()


def test_wide_table_fits_100_columns_with_a_key():
    comps = {c: 0.875 for c in NUPLAN_COMPONENTS} | {"background_collisions": 12.0}
    types = {f"type_{i:02d}_{'x' * i}": 80.0 + i for i in range(8)}
    rows = [dict(r, components=comps, per_type=types, policy=f"run_a:{r['policy']}") for r in ROWS]
    rows[-3] = dict(rows[-3], score_std=12.345)  # sft_ppo: collapsed, a long score and note
    results = {"benchmark": "nuplan_like", "split": "hard20", "rows": rows,
               "meta": {"note": "A long note that wraps at the console width: " + "word " * 40}}
    text = _render(results)
    lines = text.splitlines()
    assert max(len(line) for line in lines) <= 100
    short = abbreviations(NUPLAN_COMPONENTS)
    key = next(line for line in lines if line.startswith("key: "))
    key_text = " ".join(lines[lines.index(key):])  # the key may go on over further lines
    for name in NUPLAN_COMPONENTS:
        assert f"{short[name]} = {name}" in key_text, name
        assert short[name] in text.split("key: ")[0], name  # every abbreviation heads a column
    assert "backgrou" not in text.replace("background_collisions", "")  # no header chopped mid-word
    assert short["background_collisions"] == "BC" and short["time_to_collision_within_bound"] == "TTCWB"
    for r in rows:  # every policy name whole, in every table
        assert text.count(r["policy"]) >= 2, r["policy"]
    assert "COLLAPSED:" in text and "(continued)" in text


def test_narrow_table_keeps_full_headers():
    rows = [dict(r, components={"value": 0.8, "switch_rate": 0.1, "stale_rate": 0.05}) for r in ROWS[:5]]
    text = _render({"benchmark": "synthetic", "split": "test", "rows": rows}, per_type=False)
    assert max(len(line) for line in text.splitlines()) <= 100
    assert "switch_rate" in text and "key: " not in text and "(continued)" not in text


def test_synthetic_table_wraps_headers_at_words():
    comps = {"value": 0.8, "switch_rate": 0.1, "stale_rate": 0.05}
    rows = [dict(r, components=comps, score_std=0.0) for r in ROWS]  # one seed, as the quick demo prints
    text = _render({"benchmark": "synthetic", "split": "test", "rows": rows}, per_type=False)
    assert max(len(line) for line in text.splitlines()) <= 100
    assert "stale_" in text and "switch_" in text and "key: " not in text and "(continued)" not in text
    assert "COLLAPSED:" in text and "QUERY" in text  # the note wraps at spaces
    rows = [dict(r, components=comps) for r in ROWS]  # "82.00 ± 0.50" is too wide for wrapped headers
    text = _render({"benchmark": "synthetic", "split": "test", "rows": rows}, per_type=False)
    assert max(len(line) for line in text.splitlines()) <= 100
    assert "key: StR = stale_rate, SwR = switch_rate" in text


def test_abbreviations_are_unique():
    short = abbreviations(["speed", "stale_rate", "switch_rate", "s_r", "value"])
    assert short["speed"] == "speed" and short["value"] == "value"
    assert len(set(short.values())) == 5 and (short["stale_rate"], short["switch_rate"]) == ("StR", "SwR")


def test_plot_labels_do_not_overlap(tmp_path):
    from matplotlib.text import Text

    crowded = ROWS + [_row(f"every_{k}", 79.0 + 0.1 * k, 0.3 + 0.005 * k) for k in range(6, 12)]
    results = {"benchmark": "b", "split": "test", "rows": crowded}
    fig, labels = score_vs_compute_figure(results)
    fig.canvas.draw()
    renderer = fig.canvas.get_renderer()
    boxes = [Text.get_window_extent(t, renderer) for t in labels]
    frame = fig.axes[0].get_window_extent(renderer)
    assert sorted(t.get_text() for t in labels) == sorted(r["policy"] for r in crowded)
    for i, a in enumerate(boxes):
        assert frame.x0 <= a.x0 and a.x1 <= frame.x1 and frame.y0 <= a.y0 and a.y1 <= frame.y1, labels[i].get_text()
        for j in range(i + 1, len(boxes)):
            assert not a.overlaps(boxes[j]), (labels[i].get_text(), labels[j].get_text())
    legend = [t for t in fig.axes[0].get_legend().get_texts()]
    assert any("Pareto front" in t.get_text() for t in legend)
    assert any("privileged" in t.get_text() for t in legend) and any("collapsed" in t.get_text() for t in legend)
    path = plot_score_vs_compute(results, tmp_path / "p.png")
    assert path.stat().st_size > 10_000


@pytest.mark.parametrize("rows", [[], [_row("never", float("nan"), 0.0)]])
def test_plot_of_empty_or_nan_rows_still_writes(tmp_path, rows):
    assert plot_score_vs_compute({"benchmark": "b", "split": "s", "rows": rows}, tmp_path / "e.png").exists()
