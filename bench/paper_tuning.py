"""How the world-model baselines' reward weighting was chosen: every candidate, scored without planning.

    .venv/bin/python bench/paper_tuning.py [--sizes 150] [--weightings 0 0.5 1] [--out bench/results/paper_tuning.json]

For each task, baseline, data size and reward-weighting exponent ``q`` (``TrainConfig.reward_weighting``):
train on random-exploration data of a layout (seed 0, as the benchmark's cells), then report the
scores ``bench/paper.py`` can select ``q`` by on the model's own early-stopping episodes (reward
macro-F1, average precision of the reward-1 probability), the average precision and the recall /
precision of reward 1 on the held-out random episodes (what the table reports), with the training
time and epochs. No test rollouts: this is the part of a baseline's tuning that can be done
without looking at success rates.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

import torch  # noqa: E402

from bench.paper_metrics import fmt_ratio, predicted_values, reward_table  # noqa: E402
from bench.paper_runs import REWARD_VALUES, cached_dataset, prefix, seeds_of, selection_scores  # noqa: E402
from model.baselines import BASELINES, make_config, train_baseline  # noqa: E402
from model.dbn import split_episodes  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    torch.set_num_threads(1)
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--tasks", nargs="+", default=["painting", "tire"])
    parser.add_argument("--sizes", nargs="+", type=int, default=[150])
    parser.add_argument("--weightings", nargs="+", type=float, default=[0.0, 0.5, 1.0])
    parser.add_argument("--baselines", nargs="+", default=list(BASELINES), choices=list(BASELINES))
    parser.add_argument("--layout", type=int, default=0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-epochs", type=int, default=50)
    parser.add_argument("--held-out-episodes", type=int, default=50)
    parser.add_argument("--cache", type=Path, default=REPO / "bench" / "results" / "paper-quick" / "data")
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "paper_tuning.json")
    args = parser.parse_args(argv)
    streams = seeds_of(args.seed)
    rows = []
    for task in args.tasks:
        data = cached_dataset(args.cache, task, args.layout, max(args.sizes), streams["train"])
        held_out = cached_dataset(args.cache, task, args.layout, args.held_out_episodes, streams["held_out"])
        for size in args.sizes:
            train = prefix(data, size)
            for name in args.baselines:
                for q in args.weightings:
                    config = make_config(name, max_epochs=args.max_epochs, reward_weighting=q)
                    started = time.perf_counter()
                    model = train_baseline(name, train, config, args.seed)
                    seconds = time.perf_counter() - started
                    _, val_idx = split_episodes(train.n_episodes, config.validation_fraction, args.seed)
                    val = train.subset(val_idx)
                    val_probs, held_probs = model.predict_dataset(val)[0], model.predict_dataset(held_out)[0]
                    val_scores = selection_scores(val_probs, model.reward_support, val.rewards)
                    held_scores = selection_scores(held_probs, model.reward_support, held_out.rewards)
                    table = reward_table(held_out.rewards, predicted_values(held_probs, model.reward_support),
                                         REWARD_VALUES)
                    row = {"task": task, "size": size, "steps": train.n_steps, "baseline": name,
                           "reward_weighting": q, "validation_macro_f1": val_scores["macro_f1"],
                           "validation_average_precision": val_scores["average_precision"],
                           "held_out_average_precision": held_scores["average_precision"],
                           "validation_rewarded_steps": int((val.rewards == 1.0).sum()),
                           "held_out_reward_1": table["1.0"], "train_seconds": seconds,
                           "epochs": model.report.epochs if model.report else None,
                           "best_epoch": model.report.best_epoch if model.report else None}
                    rows.append(row)
                    r1 = table["1.0"]
                    ap = row["validation_average_precision"]
                    print(f"{task:8s} n{size:<4d} {name:16s} q={q:<4g} val macro-F1 {row['validation_macro_f1']:.3f}  "
                          f"AP {'n/a' if ap is None else f'{ap:.4f}'}  "
                          f"held-out r1 R/P {fmt_ratio(r1['recall'])}/{fmt_ratio(r1['precision'])}  "
                          f"{seconds:5.1f}s, {row['epochs']} epochs (best {row['best_epoch']})", flush=True)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"args": {k: str(v) if isinstance(v, Path) else v for k, v in vars(args).items()},
                                    "rows": rows}, indent=1))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
