"""The quick-start example of the README and the documentation (docs/examples/quickstart.py) runs as shown."""
import os
import re
import subprocess
import sys

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
QUICKSTART = os.path.join(REPO, "docs", "examples", "quickstart.py")


def test_the_readme_shows_the_quick_start_file():
    with open(os.path.join(REPO, "README.md"), encoding="utf-8") as f:
        blocks = re.findall(r"```python\n(.*?)```", f.read(), re.S)
    with open(QUICKSTART, encoding="utf-8") as f:
        body = f.read().split("\n", 1)[1]  # without its "# quickstart.py: …" title line
    assert body in blocks, "README's python example differs from docs/examples/quickstart.py"


def test_the_quick_start_runs_and_prints_what_its_comments_say():
    r = subprocess.run([sys.executable, QUICKSTART], capture_output=True, text=True, timeout=600, cwd=REPO)
    assert r.returncode == 0, r.stderr
    first, second = r.stdout.strip().splitlines()
    ratio, shape = first.split(" ", 1)
    assert 0.0 < float(ratio) < 1.0 and shape == "(601, 2)"  # in the funnel; 60 s / 0.1 s + 1 rows of ξ
    assert second == "(64,)"
