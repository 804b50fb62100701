"""Regenerate card.md of committed zoo checkpoints from their config and metrics (after a change
to an architecture's CARD text or to zoo/card.py) and update the zoo index's sha256.

    .venv/bin/python scripts/refresh_cards.py [NAME ...]     (default: every model under repo:zoo/weights)
"""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
from pathlib import Path

from clutterbench.zoo import hub
from clutterbench.zoo.card import model_card
from clutterbench.zoo.checkpoint import load_checkpoint


def main(names: list[str]) -> int:
    index = hub.load_index()["models"]
    names = names or sorted(n for n, e in index.items() if e["url"].startswith("repo:"))
    for name in names:
        src = hub.resolve(name)
        model = load_checkpoint(src)
        config = json.loads((src / "config.json").read_text())
        metrics = json.loads((src / "metrics.json").read_text())
        card = model_card(model, config, metrics)
        if (src / "card.md").read_text() == card:
            print(f"{name}: card unchanged")
            continue
        with tempfile.TemporaryDirectory() as tmp:
            d = Path(tmp) / name
            shutil.copytree(src, d)
            (d / "card.md").write_text(card)
            hub.push(d, name, str(hub.REPO_ROOT / index[name]["url"][5:]))
        print(f"{name}: card regenerated")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
