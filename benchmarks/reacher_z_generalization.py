"""
Does the trained Reacher agent's observation model Z overfit its replay buffer? Z's scoring head (``--reset head``,
the default: the observation encoder and LSTM, whose states the buffer stores with each transition, are kept) or all
of Z is re-initialised and trained from scratch with its own loss (eq. 2: the true state against the stored
particles and the proposer's samples) on the buffer's episodes except a held-out tenth, and scored every ``--every``
updates on both parts: Z's loss; how often Z ranks the true state above the stored belief mean (the belief the agent
had when it acted), with the mean logit gap; and how often it ranks the true state above the same state with its
target moved by ``--offset`` m (which only the geometry of the distance reading can tell on unseen episodes). A Z
that learned the observation's geometry scores the two parts alike; one that memorises its training episodes pulls
ahead on them and falls behind on the held-out ones. ``--no-history`` zeroes the stored LSTM state (Z then sees o_t
alone, as with ``lstm_layers=0``); ``--weight-decay``, ``--uniform-negatives`` and ``--instance-noise`` are
regularisers to compare.

    MUJOCO_GL=egl python benchmarks/reacher_z_generalization.py --run-dir runs/reacher_observed/dualsmc_seed0 \
        [--updates 6000] [--every 500] [--reset head|all] [--weight-decay 0] [--uniform-negatives N] \
        [--instance-noise S] [--no-history] [--label NAME]

Seed 0 for the split, the initialisation and the batches; one torch thread. Prints one row per check and writes
``benchmarks/results/reacher_z_generalization_LABEL.json``. Nothing is saved back to the run.
"""

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch as th

ROOT = Path(__file__).resolve().parents[1]
TARGET = slice(6, 8)  # the target's (x, y) in ModifiedReacher-v0's state


def reset_parameters(module: th.nn.Module) -> None:
    """Re-initialise every layer of ``module`` as at construction (PyTorch's defaults)."""
    for layer in module.modules():
        if layer is not module and hasattr(layer, "reset_parameters"):
            layer.reset_parameters()


def samples(buffer: Any, index: np.ndarray, no_history: bool) -> Any:
    """The buffer's transitions ``index``, with the stored LSTM state zeroed when ``no_history``."""
    data = buffer._get_samples(index)
    if no_history:
        data = data._replace(hidden_h=th.zeros_like(data.hidden_h), hidden_c=th.zeros_like(data.hidden_c))
    return data


def score(model: Any, buffer: Any, index: np.ndarray, offset: float, no_history: bool, chunk: int = 2000) -> dict[str, float]:
    """
    On the transitions ``index``: Z's loss, P(Z(true state) > Z(stored belief mean)) with the mean logit gap, and
    P(Z(true state) > Z(the true state with its target moved by ``offset`` m in a fixed random direction)), which
    only the observation's geometry (the distance reading against the fingertip) can answer on held-out episodes.
    """
    z_model, logs, losses = model.policy.observation_model, {}, []
    ranked, gaps, moved = [], [], []
    generator = th.Generator().manual_seed(1)
    for start in range(0, len(index), chunk):
        data = samples(buffer, index[start : start + chunk], no_history)
        angle = 2 * np.pi * th.rand(len(data.states), generator=generator)
        shifted = data.states.clone()
        shifted[:, TARGET] += offset * th.stack([th.cos(angle), th.sin(angle)], -1)
        with th.no_grad():
            losses.append(float(model._filter_losses(data, logs)[0].compute()) * len(data.states))
            features, _ = z_model.encode(data.observations, (data.hidden_h, data.hidden_c))
            logits = z_model.logits(features, th.stack([data.states, data.belief_mean, shifted], 1))
        true, mean, off = logits.unbind(1)
        ranked.append((true > mean).float().numpy())
        gaps.append((true - mean).numpy())
        moved.append((true > off).float().numpy())
    return {
        "z_loss": sum(losses) / len(index),
        "true_above_belief": float(np.concatenate(ranked).mean()),
        "logit_gap": float(np.concatenate(gaps).mean()),
        "true_above_offset": float(np.concatenate(moved).mean()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run-dir", default="runs/reacher_observed/dualsmc_seed0")
    parser.add_argument("--updates", type=int, default=6000)
    parser.add_argument("--every", type=int, default=500)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--held-out", type=float, default=0.1, help="fraction of the buffer's episodes held out")
    parser.add_argument("--weight-decay", type=float, default=0.0, help="AdamW's decoupled weight decay for Z")
    parser.add_argument(
        "--uniform-negatives",
        type=int,
        default=None,
        help="discriminator_uniform_negatives for this training (default: the run's)",
    )
    parser.add_argument(
        "--reset",
        choices=["head", "all"],
        default="head",
        help="re-initialise Z's scoring head only (the observation encoder and LSTM, whose states the buffer stores, "
        "kept) or all of Z",
    )
    parser.add_argument(
        "--instance-noise",
        type=float,
        default=0.0,
        help="std of Gaussian noise added to the true state in training, as a fraction of each component's half-range "
        "(the observed components then reset to their observed values)",
    )
    parser.add_argument(
        "--no-history",
        action="store_true",
        help="zero the stored LSTM state in training and scoring: Z then sees o_t alone (a Markov likelihood)",
    )
    parser.add_argument("--offset", type=float, default=0.05, help="target offset (m) of the geometry check")
    parser.add_argument("--episode-steps", type=int, default=50, help="ModifiedReacher-v0's fixed episode length")
    parser.add_argument("--label", default="default")
    args = parser.parse_args()
    th.set_num_threads(1)
    th.manual_seed(0)
    import dualsmc_envs  # noqa: F401  (registers the domain)
    from _results import load_run  # benchmarks/ (the script's folder is on sys.path)

    run_dir = Path(args.run_dir)
    model = load_run(run_dir, with_buffer=True)
    buffer = model.replay_buffer
    if args.uniform_negatives is not None:
        model.discriminator_uniform_negatives = args.uniform_negatives
    if buffer.full or buffer.pos % args.episode_steps:
        raise SystemExit("the buffer must hold whole episodes from its start (not wrapped, pos a multiple of the length)")
    n_episodes = buffer.pos // args.episode_steps
    rng = np.random.default_rng(0)
    held = rng.random(n_episodes) < args.held_out
    episode_of = np.arange(buffer.pos) // args.episode_steps
    train_index, held_index = np.flatnonzero(~held[episode_of]), np.flatnonzero(held[episode_of])
    check_train = np.sort(rng.choice(train_index, size=len(held_index), replace=False))  # same size as held-out

    z_model = model.policy.observation_model
    reset_parameters(z_model.head if args.reset == "head" else z_model)
    optimizer = th.optim.AdamW(z_model.parameters(), lr=model.learning_rate, weight_decay=args.weight_decay)
    normalizer = model.policy.normalizer
    half_range = (normalizer.high - normalizer.low) / 2
    rows, logs, start = [], {}, time.perf_counter()
    print(f"{n_episodes} episodes: {int((~held).sum())} for training, {int(held.sum())} held out; label {args.label}")
    columns = ("Z loss", "true > belief", "gap", f"true > {args.offset} m off")
    print("| updates | " + " | ".join(f"{part}: {c}" for part in ("train", "held-out") for c in columns) + " |")
    print("|---" * (1 + 2 * len(columns)) + "|")
    for update in range(args.updates + 1):
        if update % args.every == 0:
            row = {
                "updates": update,
                "train": score(model, buffer, check_train, args.offset, args.no_history),
                "held_out": score(model, buffer, held_index, args.offset, args.no_history),
            }
            rows.append(row)
            cells = [
                f"{r['z_loss']:.3f} | {100 * r['true_above_belief']:.1f} % | {r['logit_gap']:.2f} | "
                f"{100 * r['true_above_offset']:.1f} %"
                for r in (row["train"], row["held_out"])
            ]
            print(f"| {update} | {cells[0]} | {cells[1]} |", flush=True)
        if update == args.updates:
            break
        data = samples(buffer, rng.choice(train_index, size=args.batch_size), args.no_history)
        if args.instance_noise > 0:  # instance noise on the real sample (a GAN regulariser against memorising points)
            noisy = data.states + args.instance_noise * half_range * th.randn_like(data.states)
            data = data._replace(states=model.particle_filter.condition(noisy.unsqueeze(1), data.observations)[:, 0])
        loss = model._filter_losses(data, logs)[0].compute()  # Z's loss (eq. 2); P is the run's, unchanged
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    result = {
        "run_dir": str(run_dir),
        "label": args.label,
        "episodes": {"train": int((~held).sum()), "held_out": int(held.sum())},
        "batch_size": args.batch_size,
        "weight_decay": args.weight_decay,
        "reset": args.reset,
        "instance_noise": args.instance_noise,
        "no_history": args.no_history,
        "uniform_negatives": model.discriminator_uniform_negatives,
        "offset_m": args.offset,
        "seconds": round(time.perf_counter() - start, 1),
        "rows": rows,
    }
    out = ROOT / "benchmarks" / "results" / f"reacher_z_generalization_{args.label}.json"
    out.write_text(json.dumps(result, indent=1))
    print(f"{result['seconds']:.0f} s; wrote {out}")


if __name__ == "__main__":
    main()
