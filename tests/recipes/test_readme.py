"""The README's pipeline example runs as written (a user's first copy-paste)."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"


def test_readme_python_example_runs():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README.md lost its Python example"
    namespace: dict = {}
    for block in blocks:
        exec(compile(block, str(README), "exec"), namespace)
    rollout = namespace["rollout"]
    assert rollout.batch_size == (100,)
    action = rollout["action"]
    assert action.abs().max() <= 1.0
    assert rollout["next", "reward"].isfinite().all()
