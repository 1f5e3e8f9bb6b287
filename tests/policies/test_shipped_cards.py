"""Each shipped policy's card shows the figures of the evaluation files beside it, so the two cannot drift."""

import json

import pytest

from flipperctl.policies.learning.shipping import eval_table
from flipperctl.policies.runtime.exported import SHIPPED_DIR

FOLDERS = sorted(p for p in SHIPPED_DIR.iterdir() if (p / "policy.json").exists())


@pytest.mark.parametrize("folder", FOLDERS, ids=[f.name for f in FOLDERS])
def test_the_card_table_is_the_one_its_eval_files_give(folder):
    evals = {f.stem[len("eval_"):]: json.loads(f.read_text())["summary"] for f in sorted(folder.glob("eval_*.json"))}
    assert evals, f"{folder} has no eval_SUITE.json"
    table = "\n".join(eval_table(evals))
    assert table in (folder / "README.md").read_text(), f"{folder.name}/README.md: its table differs from\n{table}"
