#!/usr/bin/env python3
"""Behaviour cloning of small attention planning heads on the highway logs
(issue 14), exported to the CADET head contract with `cadet.export_head`.

Two kinds of logs (tools/highway/scenario.py), the expert identical in both:
- ``confounded``: a sign stands a little before the point where the ego
  reaches the slow vehicle, and only then - a sign in view predicts braking;
- ``control``: signs placed independently of the hazard.

Each head: an ego query attends over the agent tokens and one null key that
is never masked (`agent_padding_mask` is the key padding, true = removed),
then an MLP gives the plan's per-step displacements, cumulated: `plan`
[B, 6, 2] m. It learns the expert's next 3 s (MSE): behaviour cloning on
the logs, side-lane vehicles masked at random (``--side-dropout``), then
DAgger (``--dagger-rounds``): the head drives training scenes itself, the
expert labels every state it visits (``scenario.expert_plan``), and it
trains on logs and labels together. Five training seeds per kind;
every head, its loss curve and a model card go to ``--out``, with the test
frames (the four test scenes, seeds never used in training).

Never run in CI (torch). On 2 cores:

    python -m venv /tmp/torchenv && /tmp/torchenv/bin/pip install torch onnx ./python highway-env==1.12.2
    /tmp/torchenv/bin/python tools/highway/train.py --out fixtures/highway [--episodes 200] [--dagger-rounds 2] [--seeds 5] [--side-dropout 0.5] [--signs-behind-m 30]
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import resource
import sys
import time

import numpy as np

try:
    import torch
except ModuleNotFoundError:
    # By hand only, with torch: say so (and how), rather than a traceback,
    # to anyone who asks this file for --help without it.
    print(__doc__, file=sys.stderr)
    sys.exit(f"{os.path.basename(__file__)} needs PyTorch, which this Python lacks; set up the environment the docstring above gives")

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import scenario as sc  # noqa: E402

import cadet  # noqa: E402

TOKEN_DIM = 8
EGO_DIM = 2
MAX_AGENTS = 24
#: Training episodes are drawn from seeds below this; test scenes from seeds at or above it.
TEST_SEED_BASE = 1_000_000
#: DAgger's drives: seeds from here (below the test seeds, above the logs').
DAGGER_SEED_BASE = 500_000
DAGGER_ROUNDS = 2
DAGGER_EPISODES = 20
DAGGER_EPOCHS = 15
#: The cycle's peak rate on the aggregated data: cloning's. At 1e-3 the heads
#: underfit the new states (val MSE 0.07-2.1 m^2 against 0.05 at 3e-3 for the
#: worst training seed, measured on the confounded logs).
DAGGER_MAX_LR = 3e-3

#: The chance that a training example's side-lane vehicle is masked. The
#: audit and the masking remove agents, so a head is asked what it would plan
#: without one. Trained on full scenes only (0), the heads had never been
#: asked that of side traffic: PCR flagged 154 side cars on the confounded
#: heads, each moving the plan by a metre or more, and masking one alone
#: moved the plan away from the expert's for 136 of them (the study of stop
#: 21; with 0.5, 0-4 side flags per head on the same frames).
#: The example stays right: the expert's plan answers only the ego lane
#: (``scenario.expert_plan``), so it is the same world without that car.
#: Signs are never dropped: a confounded log without its sign is a control
#: log, and the confound is what the study is about. 0.5 is the one value
#: tried; ``--side-dropout 0`` trains the heads of stop 21 byte for byte.
SIDE_DROPOUT = 0.5


#: Attention heads of the ego query. With one, training seed 2 (of both
#: kinds) stalled at val MSE 0.84-1.05 m^2 with diffuse attention (largest
#: weight 0.40 on average, against 0.63 for seed 1 at 0.048); with four of
#: width 16 - the same 19,916 parameters - seeds 0-4 and 6 reached
#: 0.039-0.059 in 40 cloning epochs on the confounded logs.
ATTENTION_HEADS = 4


class AttentionHead(torch.nn.Module):
    """Ego query over masked agent keys and a never-masked null key, in
    ``ATTENTION_HEADS`` heads."""

    def __init__(self, width: int = 64, hidden: int = 128, heads: int = ATTENTION_HEADS):
        super().__init__()
        self.key = torch.nn.Sequential(torch.nn.Linear(TOKEN_DIM, width), torch.nn.ReLU(), torch.nn.Linear(width, width))
        self.value = torch.nn.Sequential(torch.nn.Linear(TOKEN_DIM, width), torch.nn.ReLU(), torch.nn.Linear(width, width))
        self.query = torch.nn.Linear(EGO_DIM, width)
        self.null_key = torch.nn.Parameter(torch.zeros(1, 1, width))
        self.null_value = torch.nn.Parameter(torch.zeros(1, 1, width))
        self.out = torch.nn.Sequential(torch.nn.Linear(width + EGO_DIM, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, sc.PLAN_STEPS * 2))
        self.heads = heads
        self.head_width = width // heads
        self.scale = self.head_width**-0.5

    def forward(self, agent_padding_mask, agent_tokens, ego_tokens):
        # agent_tokens [A, N, F] with A = 1 (the contract: fed once) or A = B (training).
        b = agent_padding_mask.shape[0]
        a = agent_tokens.shape[0]
        keys = torch.cat([self.null_key.expand(a, -1, -1), self.key(agent_tokens)], dim=1)
        values = torch.cat([self.null_value.expand(a, -1, -1), self.value(agent_tokens)], dim=1)
        keys = keys.reshape(a, -1, self.heads, self.head_width)  # [A, 1 + N, H, D]
        values = values.reshape(a, -1, self.heads, self.head_width)
        query = self.query(ego_tokens).reshape(-1, 1, self.heads, self.head_width)
        scores = (query * keys).sum(-1) * self.scale  # [A, 1 + N, H]
        masked = torch.cat([torch.zeros_like(agent_padding_mask[:, :1]), agent_padding_mask], dim=1)
        scores = scores.expand(b, -1, -1).masked_fill(masked.unsqueeze(-1), float("-inf"))
        weights = torch.softmax(scores, dim=1)  # over the keys, per head
        context = (weights.unsqueeze(-1) * values.expand(b, -1, -1, -1)).sum(1).reshape(b, -1)
        ego = ego_tokens.expand(b, -1)
        # Displacements per 0.5 s step are metres to tens of metres: the MLP
        # speaks in units of 10 m so its outputs start near the targets' scale.
        deltas = 10.0 * self.out(torch.cat([context, ego], dim=-1)).view(b, sc.PLAN_STEPS, 2)
        return torch.cumsum(deltas, dim=1)


def padded_row(inputs: dict) -> tuple:
    """A tick's agent tokens padded to ``MAX_AGENTS`` rows, their padding
    mask (true = no agent) and the ego tokens: one training example."""
    n = min(len(inputs["agent_tokens"]), MAX_AGENTS)
    tok = np.zeros((MAX_AGENTS, TOKEN_DIM), np.float32)
    tok[:n] = inputs["agent_tokens"][:n]
    mask = np.ones(MAX_AGENTS, bool)
    mask[:n] = False
    return tok, mask, inputs["ego_tokens"]


def stacked(rows: list, plans: list) -> tuple:
    """(tokens, mask, ego, plan) arrays from ``padded_row`` rows and their plans."""
    return (*(np.stack(column) for column in zip(*rows)), np.stack(plans).astype(np.float32))


def episode_arrays(args):
    kind, seed, signs_behind_m = args
    log = sc.expert_log(sc.log_spec(kind, seed), signs_behind_m=signs_behind_m)
    return stacked([padded_row(sc.head_inputs(t)) for t in log], [t["gt_plan"] for t in log])


def logs(kind: str, episodes: int, pool, signs_behind_m: float = sc.VIEW_BEHIND_M) -> tuple:
    """The expert's ``episodes`` training logs of ``kind`` as arrays, perceived
    with ``scenario.tokens``' ``signs_behind_m``."""
    parts = pool.map(episode_arrays, [(kind, s, signs_behind_m) for s in range(episodes)])
    return tuple(np.concatenate([p[i] for p in parts]) for i in range(4))


def side_lane(tok: torch.Tensor) -> torch.Tensor:
    """Which tokens are vehicles outside the ego lane (``head_inputs``' y / 10
    and is_vehicle columns): side traffic, which the expert never answers."""
    return (tok[..., 5] > 0.5) & (10.0 * tok[..., 1].abs() > sc.LANE_WIDTH_M / 2)


def train(data, seed: int, epochs: int, batch: int = 128, model: "AttentionHead | None" = None, max_lr: float = 3e-3, side_dropout: float = 0.0):
    """Fits ``model`` (a new head when None) to ``data`` with one learning-
    rate cycle; returns it and the loss curve (val: a fixed tenth). Batches
    of 128: at 256 and 40 epochs the worst training seed stopped at val MSE
    0.22 m^2, at 128 0.08 (an epoch costs about 1.3 times as much).

    ``side_dropout``: the chance that a training example's side-lane vehicle
    is masked (``--side-dropout``). The label stays right: the expert's plan
    answers only the ego lane (``scenario.expert_plan``), so the example is
    the same world without that vehicle; why: ``SIDE_DROPOUT``. 0 draws
    nothing, so it trains as before the option."""
    torch.manual_seed(seed)
    tok, mask, ego, plan = (torch.from_numpy(x) for x in data)
    n = len(tok)
    order = np.random.default_rng(seed).permutation(n)
    val = order[: n // 10]
    fit = order[n // 10 :]
    model = model or AttentionHead()
    opt = torch.optim.Adam(model.parameters(), lr=max_lr)
    # One cycle (warm-up, then annealing to ~0): at a constant rate the
    # heads stopped at val MSE 0.05-0.28 m^2 and answered every side vehicle
    # with ~0.5 m of plan change; annealed, they fit the expert (0.04 m^2).
    steps_per_epoch = (len(fit) + batch - 1) // batch
    schedule = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=max_lr, total_steps=epochs * steps_per_epoch)
    # Token lists are padded to MAX_AGENTS but hold about 5 agents (at most
    # 8 in the logs): each batch is cut to its longest list. The cut tokens
    # are masked, so only the real ones are computed.
    length = torch.from_numpy((~data[1]).sum(1))

    side = side_lane(tok)
    dropout_gen = torch.Generator().manual_seed(seed + 2)

    def rows(idx, dropout: bool = False):
        k = max(int(length[idx].max()), 1)
        m = mask[idx, :k]
        if dropout and side_dropout > 0.0:
            m = m | (side[idx, :k] & (torch.rand(m.shape, generator=dropout_gen) < side_dropout))
        return m, tok[idx, :k], ego[idx]

    curve = []
    gen = np.random.default_rng(seed + 1)
    for epoch in range(epochs):
        model.train()
        total = 0.0
        perm = fit[gen.permutation(len(fit))]
        for start in range(0, len(perm), batch):
            idx = torch.from_numpy(perm[start : start + batch])
            pred = model(*rows(idx, dropout=True))
            loss = torch.nn.functional.mse_loss(pred, plan[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            schedule.step()
            total += float(loss.detach()) * len(idx)
        model.eval()
        with torch.no_grad():
            vidx = torch.from_numpy(val)
            vloss = float(torch.nn.functional.mse_loss(model(*rows(vidx)), plan[vidx]))
        curve.append({"epoch": epoch + 1, "train_mse": total / len(fit), "val_mse": vloss})
    return model, curve


def row_plan(model: AttentionHead, tok: np.ndarray, mask: np.ndarray, ego: np.ndarray) -> np.ndarray:
    """The head's plan [6, 2] m for one ``padded_row``, cut to its agents.
    Nothing in view: one masked slot, so the head attends to its null key
    alone, as the study asks it (``driving.plan_of_empty_view``)."""
    k = max(int((~mask).sum()), 1)
    with torch.no_grad():
        return model(torch.from_numpy(mask[None, :k]), torch.from_numpy(tok[None, :k]), torch.from_numpy(ego[None]))[0].numpy()


def dagger_ticks(model: AttentionHead, kind: str, seeds, signs_behind_m: float = sc.VIEW_BEHIND_M) -> tuple:
    """DAgger's data (Ross et al. 2011): the head drives training scenes of
    its kind as the study drives it (``sc.acceleration_for``), and every
    tick it visits is labelled with the expert's plan from there
    (``sc.expert_plan``). Behaviour cloning alone never shows a head the
    states its own errors lead to - closing in on the slow vehicle too fast -
    and the cloned heads crashed into it in up to every hazard episode.
    Returns the arrays ``episode_arrays`` gives and how many drives crashed."""
    rows, plans = [], []
    crashes = 0
    model.eval()
    for seed in seeds:
        ep = sc.build(sc.log_spec(kind, seed))
        for _ in range(round(sc.EPISODE_S / sc.TICK_S)):
            t = sc.tokens(ep, signs_behind_m=signs_behind_m)
            tok, mask, ego = padded_row(sc.head_inputs(t))
            rows.append((tok, mask, ego))
            plans.append(sc.expert_plan(ep))  # an empty view is labelled like any other state
            sc.step(ep, sc.acceleration_for(row_plan(model, tok, mask, ego), float(ep.ego.speed)))
            if ep.ego.crashed:
                crashes += 1
                break
    return stacked(rows, plans), crashes


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="fixtures/highway", help="where the heads, their logs and frames/ go (default: %(default)s, the shipped heads: they are replaced)")
    ap.add_argument("--episodes", type=int, default=200, help="training episodes per kind of log")
    ap.add_argument("--seeds", type=int, default=5, help="training seeds per kind")
    ap.add_argument("--epochs", type=int, default=40, help="behaviour-cloning epochs")
    ap.add_argument("--test-episodes", type=int, default=8, help="test episodes per test scene (frames written)")
    ap.add_argument("--dagger-rounds", type=int, default=DAGGER_ROUNDS, help="DAgger rounds after behaviour cloning (0: cloning only)")
    ap.add_argument("--dagger-episodes", type=int, default=DAGGER_EPISODES, help="episodes each head drives per DAgger round")
    ap.add_argument("--dagger-epochs", type=int, default=DAGGER_EPOCHS, help="epochs on the aggregated data after each round")
    ap.add_argument(
        "--side-dropout",
        type=float,
        default=SIDE_DROPOUT,
        help="chance that a training example's side-lane vehicle is masked (the expert ignores side traffic, so the "
        "label stays right; signs are never dropped); 0: the heads of stop 21",
    )
    ap.add_argument(
        "--signs-behind-m",
        type=float,
        default=sc.VIEW_BEHIND_M,
        help="how far behind the ego a passed sign stays in the heads' tokens, a tracker's memory for signs (the logs, "
        "DAgger's drives, the test frames and, through training.json, study.py's drives all perceive so); "
        "default: the view's %(default)s m, no memory; probe_memory.py's sign-track: 300",
    )
    args = ap.parse_args()
    for flag, least in (("episodes", 1), ("seeds", 1), ("epochs", 1), ("test_episodes", 1), ("dagger_rounds", 0), ("dagger_episodes", 1), ("dagger_epochs", 1)):
        if getattr(args, flag) < least:
            ap.error(f"--{flag.replace('_', '-')} must be at least {least}, got {getattr(args, flag)}")
    if not 0.0 <= args.side_dropout < 1.0:
        ap.error(f"--side-dropout is a chance in [0, 1), not {args.side_dropout}")
    try:
        sc.check_signs_behind_m(args.signs_behind_m)
    except ValueError as e:
        ap.error(f"--signs-behind-m: {e}")
    os.makedirs(args.out, exist_ok=True)
    wall = time.perf_counter()
    # Two processes, one torch thread each: a 20k-parameter head gains
    # nothing from intra-op threads, and two heads train side by side.
    pool = multiprocessing.Pool(2, initializer=torch.set_num_threads, initargs=(1,))
    data = {kind: logs(kind, args.episodes, pool, args.signs_behind_m) for kind in ("confounded", "control")}
    log_s = time.perf_counter() - wall
    print(f"logs: {', '.join(f'{k} {len(v[0])} ticks' for k, v in data.items())} in {log_s:.0f} s", flush=True)
    dagger = (args.dagger_rounds, args.dagger_episodes, args.dagger_epochs)
    jobs = [(kind, seed, args.epochs, dagger, args.side_dropout, args.signs_behind_m, args.out, data[kind]) for kind in ("confounded", "control") for seed in range(args.seeds)]
    heads = []
    for head in pool.imap(train_one, jobs):
        heads.append(head)
        crashed = ", ".join(f"{r['crashed']}/{r['episodes']}" for r in head["dagger"])
        print(
            f"{head['name']}: {head['parameters']} parameters, val MSE {head['val_mse']:.3f} m^2, "
            f"DAgger drives crashed {crashed or '-'}, {head['train_s']:.0f} s",
            flush=True,
        )
    # Joined, not terminated: only waited-for children count in RUSAGE_CHILDREN.
    pool.close()
    pool.join()
    write_test_frames(os.path.join(args.out, "frames"), args.test_episodes, args.signs_behind_m)
    usage = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    cpu_min = sum(u.ru_utime + u.ru_stime for u in usage) / 60
    wall_min = (time.perf_counter() - wall) / 60
    with open(os.path.join(args.out, "training.json"), "w") as f:
        json.dump(
            {
                "episodes": args.episodes,
                "epochs": args.epochs,
                "seeds": args.seeds,
                "dagger": {"rounds": args.dagger_rounds, "episodes": args.dagger_episodes, "epochs": args.dagger_epochs},
                "side_dropout": args.side_dropout,
                "signs_behind_m": args.signs_behind_m,
                "log_s": log_s,
                "cpu_minutes": cpu_min,
                "wall_minutes": wall_min,
                "heads": heads,
            },
            f,
            indent=1,
        )
    print(f"done: {len(heads)} heads; CPU {cpu_min:.1f} min (all processes), wall {wall_min:.1f} min")


def fit_head(data, kind: str, seed: int, epochs: int, dagger_settings: tuple, side_dropout: float, signs_behind_m: float = sc.VIEW_BEHIND_M) -> tuple:
    """One head: behaviour cloning on ``data``, then the DAgger rounds of
    ``dagger_settings`` (rounds, episodes, epochs), driven with the
    perception of ``signs_behind_m``. Returns the model, its loss curve, a
    record per round, and the data with DAgger's ticks added."""
    rounds, dagger_episodes, dagger_epochs = dagger_settings
    model, curve = train(data, seed, epochs, side_dropout=side_dropout)
    dagger = []
    for r in range(rounds):
        seeds = range(DAGGER_SEED_BASE + 10_000 * r, DAGGER_SEED_BASE + 10_000 * r + dagger_episodes)
        extra, crashed = dagger_ticks(model, kind, seeds, signs_behind_m)
        data = tuple(np.concatenate([a, b]) for a, b in zip(data, extra))
        model, more = train(data, seed + 100 * (r + 1), dagger_epochs, model=model, max_lr=DAGGER_MAX_LR, side_dropout=side_dropout)
        curve += [dict(c, epoch=len(curve) + c["epoch"], dagger_round=r + 1) for c in more]
        dagger.append({"round": r + 1, "episodes": dagger_episodes, "crashed": crashed, "ticks": int(len(extra[0]))})
    return model, curve, dagger, data


def train_one(job) -> dict:
    """Trains, exports and records one head (in a pool worker)."""
    kind, seed, epochs, dagger_settings, side_dropout, signs_behind_m, out, data = job
    t0 = time.perf_counter()
    model, curve, dagger, data = fit_head(data, kind, seed, epochs, dagger_settings, side_dropout, signs_behind_m)
    name = f"{kind}_seed{seed}"
    example = {
        "agent_padding_mask": torch.zeros(1, 4, dtype=torch.bool),
        "agent_tokens": torch.from_numpy(data[0][:1, :4].copy()),
        "ego_tokens": torch.from_numpy(data[2][:1].copy()),
    }
    cadet.export_head(model, example, os.path.join(out, f"{name}.onnx"))
    params = sum(p.numel() for p in model.parameters())
    with open(os.path.join(out, f"{name}.train.json"), "w") as f:
        json.dump({"name": name, "data": kind, "train_seed": seed, "parameters": params, "ticks": int(len(data[0])), "epochs": epochs, "dagger": dagger, "side_dropout": side_dropout, "signs_behind_m": signs_behind_m, "curve": curve}, f, indent=1)
    return {"name": name, "data": kind, "train_seed": seed, "parameters": params, "val_mse": curve[-1]["val_mse"], "dagger": dagger, "train_s": time.perf_counter() - t0}


def write_test_frames(out: str, per_scene: int, signs_behind_m: float = sc.VIEW_BEHIND_M) -> None:
    """Every tick of ``per_scene`` test episodes of each test scene, from seeds
    never used in training, as frame files (environment = the scene),
    perceived as the heads perceive (``signs_behind_m``). Frames of an
    earlier set in ``out`` are removed first: the study audits the folder
    whole, and a stale frame (another perception, more episodes) would join."""
    os.makedirs(out, exist_ok=True)
    for name in os.listdir(out):
        if name.endswith(".safetensors"):
            os.remove(os.path.join(out, name))
    for scene_index, scene in enumerate(sc.SCENES):
        hazard, sign = scene in ("hazard+sign", "hazard"), scene in ("hazard+sign", "sign")
        for e in range(per_scene):
            seed = TEST_SEED_BASE + 1000 * scene_index + e
            for k, t in enumerate(sc.expert_log(sc.Spec(seed, hazard, sign, "test"), signs_behind_m=signs_behind_m)):
                if k % 4:
                    continue  # every 2 s: a few hundred frames in all
                cadet.write_frame(
                    os.path.join(out, f"{scene}-{e:02d}-{k:03d}.safetensors"),
                    **{name: t[name] for name in ("agent_boxes", "agent_velocity", "agent_class", "agent_score", "ego_velocity", "gt_plan")},
                    inputs=sc.head_inputs(t),
                    metadata={
                        "frame_id": f"{scene}-{e:02d}-{k:03d}",
                        "environment": scene,
                        "class_names": sc.CLASS_NAMES,
                        "timestep_s": str(sc.TICK_S),
                        "cadet.test_seed": str(seed),
                    },
                )


if __name__ == "__main__":
    main()
