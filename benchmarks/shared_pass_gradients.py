"""
The shared pass's gradients against the two passes' on a trained model (``shared_proposal_pass``).

    python benchmarks/shared_pass_gradients.py --run-dir runs/neg8_twopass_seed3 [--draws 20] [--threads 1]
        [--label NAME] [--out benchmarks/results/shared_pass_gradients.json]

The tests compare the two settings' gradients on fresh or briefly trained models; this compares them where a run's
learning curve is decided, on a trained checkpoint of ``floor_positioning.py`` (``RUN/model.zip`` and its replay
buffer ``RUN/replay_buffer.pkl``). For each of ``--draws`` replay batches (and their random draws, the same for both
settings) it computes the filter's losses' gradient of every parameter both ways and reports, per draw and over all:
the largest absolute difference of a parameter's gradient divided by that gradient's largest entry (the worst
parameter), the cosine between the two settings' whole gradient vectors, the ratio of their norms, and how saturated Z
is on P's proposals (the share of proposal logits beyond ±15, where one loss's gradient underflows and the routing's
scaling matters most).
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch as th

# benchmarks/_results.py (the script's folder is on sys.path)
from _results import load_run, run_stamp, write_labelled

ROOT = Path(__file__).resolve().parents[1]


def loss_gradients(model, seed: int, part: str = "filter") -> tuple[dict[str, th.Tensor], dict[str, list[float]], th.Tensor]:
    """The gradients (by parameter name) of the filter's losses (``part`` "filter") or of the others ("rl"), their
    logged values, and the next draws of the global RNG and of the RL losses' generator, from one replay batch sampled
    under ``seed`` (the global torch and NumPy RNGs seeded first, so two settings see the same batch and draws)."""
    from sb3_dualsmc.dualsmc.dualsmc import _backward

    policy = model.policy
    th.manual_seed(seed)
    np.random.seed(seed)  # (the replay buffer samples with NumPy)
    data = model.replay_buffer.sample(model.batch_size)
    logs: dict[str, list[float]] = {}
    policy.optimizer.zero_grad(set_to_none=True)
    if model.log_ent_coef is not None:
        model.log_ent_coef.grad = None
    generator = th.Generator().manual_seed(seed)  # the RL losses' noise
    if part == "filter":
        for term in model._filter_losses(data, logs):
            _backward(term)
    elif part == "rl":
        model._rl_losses(data, logs, generator).backward()
    else:
        raise ValueError(f'part must be "filter" or "rl", not {part!r}')
    grads = {name: p.grad.clone() for name, p in policy.named_parameters() if p.grad is not None}
    if model.log_ent_coef is not None and model.log_ent_coef.grad is not None:
        grads["log_ent_coef"] = model.log_ent_coef.grad.clone()
    policy.optimizer.zero_grad(set_to_none=True)
    return grads, logs, th.cat([th.rand(1), th.rand(1, generator=generator)])


def shared_gradients_and_logits(model, seed: int) -> tuple[dict[str, th.Tensor], dict[str, list[float]], th.Tensor]:
    """:func:`loss_gradients` of the filter with the shared pass, and Z's logits of P's proposals read from that same
    pass (B, n)."""
    z_model = model.policy.observation_model
    two_stream, seen = z_model.logits_two_stream, []

    def recording(*args, **kwargs):
        logits, fooled = two_stream(*args, **kwargs)
        seen.append(fooled.detach())
        return logits, fooled

    model.shared_proposal_pass = True
    z_model.logits_two_stream = recording  # (an instance attribute over the method, removed below)
    try:
        grads, logs, _ = loss_gradients(model, seed)
    finally:
        del z_model.logits_two_stream
    if len(seen) != 1:
        raise RuntimeError(f"expected one shared pass of Z's head in the eager update, saw {len(seen)}")
    return grads, logs, seen[0]


def compare(separate: dict[str, th.Tensor], shared: dict[str, th.Tensor]) -> dict[str, float | str]:
    """The worst parameter's largest difference over its largest entry, the cosine and the norm ratio (shared over
    separate) of the whole gradient vectors."""
    if set(separate) != set(shared):
        raise ValueError(f"the settings train different parameters: {sorted(set(separate) ^ set(shared))}")
    worst, worst_name = 0.0, ""
    for name, grad in separate.items():
        scale = float(grad.abs().max())
        relative = float((shared[name] - grad).abs().max()) / scale if scale > 0 else float((shared[name]).abs().max())
        if relative >= worst:
            worst, worst_name = relative, name
    a = th.cat([separate[name].flatten() for name in sorted(separate)]).double()
    b = th.cat([shared[name].flatten() for name in sorted(separate)]).double()
    return {
        "worst_relative": worst,
        "worst_parameter": worst_name,
        "cosine": float(th.dot(a, b) / (a.norm() * b.norm())),
        "norm_ratio": float(b.norm() / a.norm()),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run-dir", required=True, help="a floor_positioning.py run folder (model.zip, replay_buffer.pkl)")
    parser.add_argument("--draws", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--label", default=None)
    parser.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "shared_pass_gradients.json"))
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    run = Path(args.run_dir)
    try:
        model = load_run(run, with_buffer=True)
    except FileNotFoundError as error:
        sys.exit(str(error))
    model.compile_update = False  # (the eager losses: what is compared, and what the logits are read from)
    if model.proposer_loss != "adversarial" or model.policy.proposer is None:
        sys.exit(f"the shared pass needs the adversarial proposer; this model has proposer_loss={model.proposer_loss!r}")
    rows = []
    for draw in range(args.draws):
        model.shared_proposal_pass = False
        separate, separate_logs, _ = loss_gradients(model, draw)
        shared, shared_logs, logits = shared_gradients_and_logits(model, draw)
        row = {
            "draw": draw,
            **compare(separate, shared),
            "saturated_share": float((logits.abs() > 15).float().mean()),
            "largest_logit": float(logits.abs().max()),
            "losses_separate": {k: v[-1] for k, v in separate_logs.items()},
            "losses_shared": {k: v[-1] for k, v in shared_logs.items()},
        }
        rows.append(row)
        print(json.dumps({k: round(v, 9) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
    results = {
        **run_stamp(0),
        "run_dir": str(run),
        "env_steps": int(model.num_timesteps),
        "discriminator_negatives": model.discriminator_negatives,
        "draws": args.draws,
        "worst_relative": max(r["worst_relative"] for r in rows),
        "min_cosine": min(r["cosine"] for r in rows),
        "norm_ratio_range": [min(r["norm_ratio"] for r in rows), max(r["norm_ratio"] for r in rows)],
        "saturated_share_max": max(r["saturated_share"] for r in rows),
        "rows": rows,
    }
    print(
        f"{args.draws} draws at {results['env_steps']} env steps: worst parameter's difference {results['worst_relative']:.2e}"
        f" of its largest entry, cosine >= 1 - {1 - results['min_cosine']:.1e}, norm ratio"
        f" {results['norm_ratio_range'][0]:.8f}-{results['norm_ratio_range'][1]:.8f}, saturated proposal logits up to"
        f" {100 * results['saturated_share_max']:.1f} %"
    )
    write_labelled({k: v for k, v in results.items() if k != "rows"} | {"rows": len(rows)}, args.label or str(run), args.out)
    data = json.loads(Path(args.out).read_text())
    data[args.label or str(run)]["rows"] = rows
    Path(args.out).write_text(json.dumps(data, indent=2) + "\n")


if __name__ == "__main__":
    main()
