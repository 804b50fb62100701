"""Model cards: a ``card.md`` generated into every checkpoint folder from its config and metrics.

Each architecture may give ``CARD = {"intended_use": ..., "limits": ...}`` as a class attribute;
the rest (parameter count, training data and its manifest hash, metrics) comes from the run.
"""

from __future__ import annotations

import json

ROLE_USE = {
    "dynamics": "Predict whether retrieving object i along direction d moves object j, from their observed particles.",
    "graph": "Predict the pairwise support relations of a whole observed scene in one pass.",
    "direction": "Propose and score retrieval directions for an object in an observed scene.",
    "affordance": "Score grasp points on an object and propose grasp poses that avoid disturbing its neighbours.",
    "policy": "Score discrete extraction motions for every object of an observed scene.",
}


def _fmt(v) -> str:
    return f"{v:.3f}" if isinstance(v, float) else str(v)


# The metrics tables' first and last columns, the others in name order: a card made at the end of
# training (the metrics in the order they were measured) and one remade from metrics.json (written
# with sorted keys) are the same text.
_LEAD = ("accuracy", "precision", "recall", "f1", "direction_success", "up_direction_success", "gain_over_up",
         "leaf_direction_success", "leaf_up_direction_success", "leaf_gain_over_up", "target_direction_success")
_TAIL = ("samples", "positive_rate", "predicted_positive_rate", "clutters")


def _metrics_table(metrics: dict) -> list[str]:
    rows = []
    named = [(split, metrics.get(split)) for split in ("train", "val", "test", "test_calibrated")]
    # a union's datasets, each on its own, in name order (metrics.json is written with sorted keys, so a
    # card made at the end of training and one remade from the file list them alike)
    for ref, parts in sorted((metrics.get("test_by_data") or {}).items()):
        named += [(f"{split} · `{ref}`", parts.get(split)) for split in ("test", "test_calibrated")]
    for split, m in named:
        if isinstance(m, dict):
            keys = [k for k in m if isinstance(m[k], (int, float))]
            rows.append((split, keys, m))
    if not rows:
        return ["(no metrics recorded)"]
    seen = list(dict.fromkeys(k for _, ks, _ in rows for k in ks))  # known columns first, in one order for every card
    keys = ([k for k in _LEAD if k in seen] + sorted(k for k in seen if k not in _LEAD + _TAIL)
            + [k for k in _TAIL if k in seen])
    out = ["| split | " + " | ".join(keys) + " |", "|---|" + "---|" * len(keys)]
    for split, _, m in rows:
        out.append(f"| {split} | " + " | ".join(_cell(m, k) for k in keys) + " |")
    if any(f"{k}_ci" in m for _, ks, m in rows for k in ks):
        out += ["", "Brackets: 95% bootstrap interval over whole clutters (`clutters` of them; the samples of one pile "
                    "are not independent)."]
    return out


def _cell(m: dict, key: str) -> str:
    if key not in m:
        return ""
    ci = m.get(f"{key}_ci")
    return _fmt(m[key]) + (f" [{ci[0]:.3f}, {ci[1]:.3f}]" if isinstance(ci, list) and len(ci) == 2 else "")


def model_card(model, config: dict, metrics: dict) -> str:
    arch = config["arch"]
    role = getattr(model, "ROLE", "?")
    card = getattr(model, "CARD", {})
    n_params = sum(p.numel() for p in model.parameters())
    tr = config.get("training", {})
    lines = [f"# {arch}", "",
             f"- role: `{role}`; parameters: {n_params:,}",
             f"- model config: `{json.dumps(config['model'], sort_keys=True)}`"]
    if tr:
        lines += [f"- trained on `{tr.get('data', '?')}` (manifest sha256 `{str(tr.get('manifest_sha256', '?'))[:16]}…`), "
                  f"{tr.get('train_samples', '?')} training and {tr.get('val_samples', 0)} validation samples",
                  f"- training: `{json.dumps(tr.get('config', {}), sort_keys=True)}`; class balancing: {tr.get('balancing', 'none')}; "
                  f"best epoch {metrics.get('best_epoch', '?')} of {metrics.get('epochs_run', '?')} by validation "
                  f"{'/'.join(tr.get('primary_metric', ['?']))}"]
    b = metrics.get("budget")
    if b:
        cost = (f"{b['cpu_core_hours']:.3f} CPU core-hours" if "cpu_core_hours" in b else f"{b.get('gpu_hours', 0):.3f} GPU-hours")
        lines.append(f"- budget: {cost} ({b['wall_s'] / 60:.1f} min wall on {b['processes']} process(es) x {b['threads']} "
                     f"thread(s), {b['device']})")
    lines += ["", "## Metrics", "", "Held-out means the dataset's `test` split (clutters from a seed range never seen "
              "in training); `val` is a share of the training clutters used to pick the epoch.", ""]
    lines += _metrics_table(metrics)
    cal = metrics.get("calibration")
    if cal and "up_margin" in cal:
        lines += ["", f"Up margin calibrated on the validation leaves: **{cal['up_margin']:.3f}** (a direction is chosen over "
                      f"straight up only if its logit beats up's by that much; validation leaf direction success "
                      f"{cal['direction_success']:.3f} there, {cal['direction_success_no_margin']:.3f} without it, always-up "
                      f"{cal['up_direction_success']:.3f}; n={cal['samples']}). The checkpoint carries it (`up_margin` in its "
                      "model config): `test` is the held-out split without it (the paper's rule), `test_calibrated` with it."]
    elif cal:
        t = cal.get("relation_threshold", cal.get("threshold"))  # metrics.json before the rename say "threshold"
        lines += ["", f"Relation threshold calibrated on the validation clutters: **{t:.2f}** (validation "
                      f"accuracy {cal['accuracy']:.3f} there, {cal['accuracy_at_0.5']:.3f} at 0.5; n={cal['samples']}); "
                      "`test_calibrated` is the held-out split at that threshold."]
        by = cal.get("by_miss_cost") or {}
        if by:
            lines += ["", "Where a missed relation costs K false ones (K · missed + false, minimised on the same validation "
                          "predictions): " + "; ".join(f"K = {k}: **{v['relation_threshold']:.2f}** (recall {v['recall']:.3f}, "
                                                       f"false positive rate {v['false_positive_rate']:.3f})" for k, v in by.items()) + "."]
    lines += ["", "## Intended use", "", card.get("intended_use", ROLE_USE.get(role, "")),
              "", "## Limits", "", card.get("limits", "Trained on simulated clutters of the scenario named above; "
                                            "other scenarios, real sensors and other object sets are out of distribution."), ""]
    return "\n".join(lines)
