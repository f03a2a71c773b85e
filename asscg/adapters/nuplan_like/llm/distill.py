"""Distil the driving LM from the deliberative planner: (prompt, answer) pairs from train-split episodes, a BPE
tokenizer, a small GPT-2 decoder trained on the answer tokens, and the figures measured on val frames.

Data: for each scene (the first ``per_type`` of each type of the split) one episode driven by the ``idm``
reference planner (cheap, non-privileged) through the core's frame step; every ``stride``-th frame the
deliberative planner of ``budget`` (the fast planner's default slow planner: the budget its weights were trained
with) plans on the frame's observation, and the pair (``prompt.render_prompt``, ``grammar.format_answer`` of
``grammar.answer_of_decision``) is kept. Each scene's pairs are cached as one JSON-lines file in a folder under
``$ASSCG_CACHE/nuplan_like/llm_data/`` keyed by split, stride, budget, driver and the prompt version
(``pairs_dir``), so a rerun only trains, a larger split reuses the scenes a smaller one labelled, and a killed
collection resumes; the episodes run through the executor (``executor``, ``workers``).

Training: teacher forcing, cross-entropy on the answer tokens and the end-of-answer token only (the prompt is
context), AdamW, cosine decay, ``epochs`` passes. Evaluation (val frames): ``parse_rate`` = fraction of answers
that parse in the grammar with a lane the prompt offered; ``decision_agreement`` = fraction of frames whose
parsed lane target, yield and stop all equal the deliberative planner's (unparsed answers count as
disagreements); ``lane_agreement``, ``yield_stop_agreement``, the mean absolute speed-factor error of parsed
answers, and the per-call latency of the in-process model [s]; once with free decoding (``val``) and once under
the answer schema with the prompt's lane targets (``val_constrained``: what the local backend and ``serve-slow``
answer). Run::

    python -m asscg.adapters.nuplan_like.llm.distill --train-per-type 20 --val-per-type 2 --stride 6 --epochs 8 \
        --executor local --workers 2

The checkpoint goes to ``configs/nuplan_like/weights/driving_lm/`` (``--out``) with the settings and figures in its
``asscg_driving_lm.json``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from asscg.core.executor import Executor, SerialExecutor, make_executor
from asscg.core.io import atomic_write_text
from asscg.core.protocols import Scenario
from asscg.core.policies import make_policy
from asscg.core.stepper import EpisodeStepper, run_stepper

from ..benchmark import NuplanLikeBenchmark
from ..fastslow.adapter import DEFAULT_SLOW_BUDGET
from ..fastslow.slow_planner import DeliberativePlanner
from ..fastslow.training import split_scenes
from ..paths import cache_root
from ..planners import make_planner
from ..planners.base import PlannerAdapter
from .driving_lm import DrivingLMConfig, build_model, config_dict, save_driving_lm, train_tokenizer
from .grammar import AnswerError, answer_of_decision, answer_schema, format_answer, parse_answer
from .planner import DRIVING_LM_DIR
from .prompt import PROMPT_VERSION, render_prompt

log = logging.getLogger("asscg")


@dataclass(frozen=True)
class DistillConfig:
    """Distillation settings (see the module docstring).

    Attributes:
        train_per_type / val_per_type: first N scenes per type of the train / val split.
        stride / val_stride: label every stride-th frame of a train / val episode [frames]; budget: the
        deliberative planner's budget.
        driver: the reference planner that drives the episodes ("idm" or "expert").
        epochs, batch_size, lr, weight_decay, warmup_frac: optimisation.
        model: the decoder's size; seed: torch seed; out: checkpoint directory; threads: torch threads.
        max_val_frames: evaluate on at most this many val frames (evenly spread); None: all.
        executor / workers: where the labelling episodes run ("serial", "local" process pool, "ray"; the pairs
        are the same for every executor).
        minority_weight: each training pair whose decision (lane, yield, stop) is not the most frequent one is
            seen this many times per epoch (1: every pair once). The majority answer (route, go) covers two thirds
            of the frames, and a model that leans on it misses the rarer yields and lane changes that matter most
            in closed loop.
        init_from: continue training this driving LM checkpoint directory (its tokenizer and weights; its
            architecture replaces ``model``) instead of a new tokenizer and model.
    """

    train_per_type: int = 2
    val_per_type: int = 1
    stride: int = 5
    val_stride: int = 5
    budget: int = DEFAULT_SLOW_BUDGET
    driver: str = "idm"
    epochs: int = 30
    batch_size: int = 16
    lr: float = 2e-3
    weight_decay: float = 0.01
    warmup_frac: float = 0.05
    model: DrivingLMConfig = DrivingLMConfig()
    seed: int = 0
    out: str = str(DRIVING_LM_DIR)
    threads: int = 1
    max_val_frames: int | None = None
    executor: str = "serial"
    workers: int = 1
    minority_weight: int = 1
    init_from: str | None = None

    def __post_init__(self):
        if self.stride < 1 or self.val_stride < 1:
            raise ValueError(f"DistillConfig.stride and val_stride must be >= 1 [frames], got {self.stride}, "
                             f"{self.val_stride}")
        if self.driver not in ("idm", "expert"):
            raise ValueError(f"DistillConfig.driver must be 'idm' or 'expert', got {self.driver!r}")
        if self.epochs < 1 or self.batch_size < 1 or not self.lr > 0 or self.minority_weight < 1:
            raise ValueError("DistillConfig: epochs, batch_size and minority_weight must be >= 1 and lr > 0")


# -- data -------------------------------------------------------------------------------------------------------

class StrideTap:
    """The schedule ``never`` (the reference planner alone) that records ``take(obs)`` every ``stride``-th frame,
    from the stepper's observation before the frame is planned (``records``)."""

    learned = False
    privileged = False
    name = "never"

    def __init__(self, stepper: EpisodeStepper, stride: int, take: Callable[[Any], dict]):
        self.base, self.stepper, self.stride, self.take = make_policy("never"), stepper, stride, take
        self.records: list[dict] = []

    def reset(self, context) -> None:
        self.base.reset(context)

    def act(self, inp):
        if inp.frame % self.stride == 0:
            self.records.append(self.take(self.stepper.obs))
        return self.base.act(inp)


def drive_and_tap(scenario: Scenario, driver: str, stride: int, take: Callable[[Any], dict]) -> list[dict]:
    """One episode of ``scenario`` driven by the reference planner ``driver``, with ``take(obs)`` recorded every
    ``stride``-th frame (raises when the episode fails)."""
    bench = NuplanLikeBenchmark()
    planner = make_planner(driver)
    adapter = PlannerAdapter(planner, privileged_source=bench.privileged_state if planner.privileged else None)
    stepper = EpisodeStepper(bench, adapter, scenario, policy_name="never").start()
    tap = StrideTap(stepper, stride, take)
    run_stepper(stepper, tap)
    if stepper.failure:
        raise RuntimeError(f"distill: the episode of {scenario.scene_id} failed: {stepper.failure}")
    return tap.records


def pair_of(slow: DeliberativePlanner, obs) -> dict:
    """The (prompt, answer) pair of one observation: the deliberative planner's decision as the answer."""
    dec = slow.plan(obs)
    return {"scene_id": obs.scene_id, "scenario_type": obs.scenario_type, "frame": int(obs.frame),
            "prompt": render_prompt(obs, slow.lane_summaries(obs)),
            "answer": format_answer(answer_of_decision(dec)), "speed_factor": float(dec.speed_factor)}


@dataclass(frozen=True)
class PairJob:
    """One scene's episode to label (a picklable executor item): ``path`` is its JSON-lines file, written
    atomically, so a collection killed part-way resumes at the scenes still missing."""

    scenario: Scenario
    stride: int
    budget: int
    driver: str
    path: str


def collect_scene_pairs(job: PairJob) -> str:
    """Drive ``job.scenario`` with the reference planner and write its (prompt, answer) pairs, unless written."""
    path = Path(job.path)
    if not path.is_file():
        slow = DeliberativePlanner(budget=job.budget)
        pairs = drive_and_tap(job.scenario, job.driver, job.stride, lambda obs: pair_of(slow, obs))
        atomic_write_text(path, "".join(json.dumps(p, sort_keys=True) + "\n" for p in pairs))
    return job.path


def pairs_dir(split: str, stride: int, budget: int, driver: str = "idm") -> Path:
    """The folder of one split's cached pairs, keyed by everything that changes them (one file per scene)."""
    key = {"split": split, "stride": stride, "budget": budget, "driver": driver, "prompt": PROMPT_VERSION}
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
    return cache_root() / "nuplan_like" / "llm_data" / f"{split}_{digest}"


def collect_pairs(split: str, per_type: int, stride: int, budget: int, driver: str = "idm",
                  executor: Executor | None = None) -> list[dict]:
    """The (prompt, answer) pairs of the first ``per_type`` scenes of each type of ``split``, in scene order.

    Each scene's pairs are cached in their own file (``pairs_dir``), so a larger ``per_type`` reuses the scenes a
    smaller one labelled, and an interrupted collection resumes; missing scenes run through ``executor`` (default:
    in this process)."""
    folder = pairs_dir(split, stride, budget, driver)
    jobs = [PairJob(sc, stride, budget, driver, str(folder / (sc.scene_id.replace("/", "__") + ".jsonl")))
            for sc in split_scenes(split, per_type)]
    todo = [j for j in jobs if not Path(j.path).is_file()]
    if todo:
        t0 = time.time()
        (executor or SerialExecutor()).map(collect_scene_pairs, todo, desc=f"distill {split} pairs")
        log.info("distill: %s: %d scenes labelled in %.0f s (%s)", split, len(todo), time.time() - t0, folder)
    return [json.loads(line) for j in jobs for line in Path(j.path).read_text().splitlines() if line]


# -- training ---------------------------------------------------------------------------------------------------

def _sequences(tokenizer, pairs: list[dict]) -> tuple[list[list[int]], list[int]]:
    """Token ids of each (prompt, answer) in the chat template, and where the answer starts."""
    ids, starts = [], []
    for p in pairs:
        prefix = tokenizer.apply_chat_template([{"role": "user", "content": p["prompt"]}], tokenize=False,
                                               add_generation_prompt=True)
        full = tokenizer.apply_chat_template([{"role": "user", "content": p["prompt"]},
                                              {"role": "assistant", "content": p["answer"]}], tokenize=False)
        a = tokenizer(prefix, add_special_tokens=False)["input_ids"]
        b = tokenizer(full, add_special_tokens=False)["input_ids"]
        if b[:len(a)] != a:
            raise RuntimeError("distill: the chat template's prefix does not tokenize as a prefix of the full turn")
        ids.append(b)
        starts.append(len(a))
    return ids, starts


def epoch_items(pairs: list[dict], minority_weight: int) -> list[int]:
    """Indices of the pairs one epoch trains on: every pair once, and each pair whose decision is not the most
    frequent one ``minority_weight - 1`` more times."""
    keys = [parse_answer(p["answer"]).decision for p in pairs]
    top = max(set(keys), key=keys.count) if keys else None
    return list(range(len(pairs))) + [i for i, k in enumerate(keys) if k != top] * (minority_weight - 1)


def train_lm(cfg: DistillConfig, train_pairs: list[dict]):
    """Tokenizer + model trained on ``train_pairs``; returns (model, tokenizer, per-epoch losses)."""
    import torch

    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    if cfg.init_from:
        from asscg.llm.local_lm import LocalCausalLM

        start = LocalCausalLM(cfg.init_from, threads=cfg.threads)
        tokenizer, model = start.tokenizer, start.model
        n_positions = int(model.config.n_positions)
    else:
        texts = [p["prompt"] for p in train_pairs] + [p["answer"] for p in train_pairs]
        tokenizer = train_tokenizer(texts, cfg.model.vocab_size)
        model = build_model(cfg.model, tokenizer, cfg.seed)
        n_positions = cfg.model.n_positions
    ids, starts = _sequences(tokenizer, train_pairs)
    order = epoch_items(train_pairs, cfg.minority_weight)
    ids, starts = [ids[i] for i in order], [starts[i] for i in order]
    longest = max(len(x) for x in ids)
    if longest > n_positions:
        raise ValueError(f"distill: a training sequence has {longest} tokens, the model's context is "
                         f"{n_positions} (raise model.n_positions)")
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    n_steps = cfg.epochs * math.ceil(len(ids) / cfg.batch_size)
    warm = max(1, int(cfg.warmup_frac * n_steps))
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda k: min(1.0, (k + 1) / warm) * 0.5 * (1 + math.cos(math.pi * min(k, n_steps) / n_steps)))
    rng = np.random.default_rng(cfg.seed)
    pad = tokenizer.pad_token_id
    losses = []
    model.train()
    for epoch in range(cfg.epochs):
        order = rng.permutation(len(ids))
        total, count = 0.0, 0
        for b in range(0, len(order), cfg.batch_size):
            batch = [order[i] for i in range(b, min(b + cfg.batch_size, len(order)))]
            width = max(len(ids[i]) for i in batch)
            x = torch.full((len(batch), width), pad, dtype=torch.long)
            y = torch.full((len(batch), width), -100, dtype=torch.long)
            att = torch.zeros((len(batch), width), dtype=torch.long)
            for r, i in enumerate(batch):
                seq = torch.tensor(ids[i])
                x[r, :len(seq)] = seq
                att[r, :len(seq)] = 1
                y[r, starts[i]:len(seq)] = seq[starts[i]:]  # the answer and its end token
            out = model(input_ids=x, attention_mask=att, labels=y)
            opt.zero_grad()
            out.loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            sched.step()
            total += float(out.loss.detach()) * len(batch)
            count += len(batch)
        losses.append(total / count)
        log.info("distill: epoch %d/%d: answer loss %.4f", epoch + 1, cfg.epochs, losses[-1])
    model.eval()
    return model, tokenizer, losses


# -- evaluation -------------------------------------------------------------------------------------------------

def _targets_of(prompt: str) -> tuple[str, ...]:
    for line in prompt.splitlines():
        if line.startswith("targets "):
            return tuple(tok.split("=")[0] for tok in line.split()[1:])
    raise ValueError("prompt has no 'targets' line")


def evaluate(lm, pairs: list[dict], max_tokens: int = 64, constrained: bool = False) -> dict:
    """The figures of the module docstring for ``lm`` (a ``LocalCausalLM``) on ``pairs``; ``constrained``: decode
    under the answer schema with the prompt's lane targets (as the local backend and ``serve-slow`` do)."""
    parsed = agree = lane_ok = ys_ok = 0
    err_f, latency, failures = [], [], {}
    for p in pairs:
        ref = parse_answer(p["answer"])
        schema = answer_schema(_targets_of(p["prompt"])) if constrained else None
        gen = lm.generate([{"role": "user", "content": p["prompt"]}], max_tokens, schema=schema)
        latency.append(gen.compute_s)
        try:
            ans = parse_answer(gen.text, _targets_of(p["prompt"]))
        except AnswerError as exc:
            reason = str(exc).split(":")[0]
            failures[reason] = failures.get(reason, 0) + 1
            continue
        parsed += 1
        lane_ok += ans.lane == ref.lane
        ys_ok += (ans.yields, ans.stop) == (ref.yields, ref.stop)
        agree += ans.decision == ref.decision
        err_f.append(abs(ans.speed_factor - ref.speed_factor))
    n = max(len(pairs), 1)
    lat = np.asarray(latency) if latency else np.zeros(1)
    return {"n_frames": len(pairs), "parse_rate": parsed / n, "decision_agreement": agree / n,
            "lane_agreement": lane_ok / n, "yield_stop_agreement": ys_ok / n,
            "speed_factor_mae": float(np.mean(err_f)) if err_f else None,
            "latency_s_mean": float(lat.mean()), "latency_s_p50": float(np.median(lat)),
            "latency_s_p90": float(np.quantile(lat, 0.9)), "parse_failures": failures}


def majority_agreement(train_pairs: list[dict], val_pairs: list[dict]) -> float:
    """Decision agreement of the constant answer most frequent in training (the floor a model must beat)."""
    keys = [parse_answer(p["answer"]).decision for p in train_pairs]
    top = max(set(keys), key=keys.count)
    val = [parse_answer(p["answer"]).decision for p in val_pairs]
    return sum(k == top for k in val) / max(len(val), 1)


def spread_frames(pairs: list[dict], n: int | None) -> list[dict]:
    """At most ``n`` of ``pairs``, evenly spread over the list (so over scenes and frames); None: all."""
    if n is None or len(pairs) <= n:
        return pairs
    idx = np.unique(np.linspace(0, len(pairs) - 1, n).round().astype(int))
    return [pairs[i] for i in idx]


def _pairs(cfg: DistillConfig) -> tuple[list[dict], list[dict]]:
    executor = make_executor(cfg.executor, cfg.workers)
    try:
        return (collect_pairs("train", cfg.train_per_type, cfg.stride, cfg.budget, cfg.driver, executor),
                collect_pairs("val", cfg.val_per_type, cfg.val_stride, cfg.budget, cfg.driver, executor))
    finally:
        executor.close()


def distill(cfg: DistillConfig) -> dict:
    """Collect, train, save, evaluate; returns the figures (also written into the checkpoint's meta)."""
    from asscg.llm.local_lm import LocalCausalLM, offline

    offline()
    t0 = time.time()
    train_pairs, val_pairs = _pairs(cfg)
    t_data = time.time() - t0
    model, tokenizer, losses = train_lm(cfg, train_pairs)
    t_train = time.time() - t0 - t_data
    model_cfg = config_dict(cfg.model)
    if cfg.init_from:  # the architecture is the starting checkpoint's, read from the model it trained
        c = model.config
        model_cfg = {"n_embd": c.n_embd, "n_head": c.n_head, "n_layer": c.n_layer, "n_positions": c.n_positions,
                     "vocab_size": c.vocab_size}
    meta = {"distill_config": {**asdict(cfg), "model": model_cfg}, "prompt_version": PROMPT_VERSION,
            "n_train_pairs": len(train_pairs), "n_val_pairs": len(val_pairs), "train_losses": losses,
            "data_s": t_data, "train_s": t_train}
    out = save_driving_lm(cfg.out, model, tokenizer, meta)
    lm = LocalCausalLM(out, threads=cfg.threads)
    val = spread_frames(val_pairs, cfg.max_val_frames)
    meta["figures"] = figures_of(lm, train_pairs, val)
    save_driving_lm(cfg.out, lm.model, lm.tokenizer, meta)
    return meta


def figures_of(lm, train_pairs: list[dict], val: list[dict]) -> dict:
    """Free and schema-constrained figures on ``val``, free ones on 40 training frames, the majority floor."""
    return {"val": evaluate(lm, val), "val_constrained": evaluate(lm, val, constrained=True),
            "train_sample": evaluate(lm, spread_frames(train_pairs, 40)),
            "majority_agreement_val": majority_agreement(train_pairs, val)}


def reevaluate(cfg: DistillConfig) -> dict:
    """Measure the checkpoint at ``cfg.out`` again on the (cached) pairs of ``cfg`` and rewrite its figures."""
    from asscg.llm.local_lm import LocalCausalLM

    lm = LocalCausalLM(cfg.out, threads=cfg.threads)
    meta = json.loads((Path(cfg.out) / "asscg_driving_lm.json").read_text())
    train_pairs, val_pairs = _pairs(cfg)
    val = spread_frames(val_pairs, cfg.max_val_frames)
    meta["figures"] = figures_of(lm, train_pairs, val)
    save_driving_lm(cfg.out, lm.model, lm.tokenizer, meta)
    return meta


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description="Distil the driving LM from the deliberative planner.")
    for name, f in DistillConfig.__dataclass_fields__.items():
        if name == "model":
            continue
        kind = {"int": int, "float": float, "str": str}.get(str(f.type).split(" ")[0], str)
        ap.add_argument("--" + name.replace("_", "-"), type=kind, default=None)
    for name in DrivingLMConfig.__dataclass_fields__:
        ap.add_argument("--model-" + name.replace("_", "-"), type=int, default=None)
    ap.add_argument("--evaluate-only", action="store_true",
                    help="measure the checkpoint at --out again (no training) and rewrite its figures")
    args = vars(ap.parse_args(argv))
    evaluate_only = args.pop("evaluate_only")
    model_kw = {k[len("model_"):]: v for k, v in args.items() if k.startswith("model_") and v is not None}
    kw = {k: v for k, v in args.items() if not k.startswith("model_") and v is not None}
    cfg = DistillConfig(**kw, model=DrivingLMConfig(**model_kw))
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    meta = reevaluate(cfg) if evaluate_only else distill(cfg)
    print(json.dumps({"out": cfg.out, **meta["figures"]}, indent=2))


if __name__ == "__main__":
    main()
