"""The package's layer contract (``[tool.importlinter]`` in pyproject.toml), checked by ``lint-imports``.

The contract: ``scripts > experiments > rollout > robots | teleoperators | envs | policies >
datasets > tasks > wbc > viz > sim > geometry > errors`` (a layer imports only the layers below it;
the plugins not each other) and no import cycle between sibling modules at any depth.
"""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def _lint(cwd: Path) -> subprocess.CompletedProcess:
    if not LINT_IMPORTS.is_file():
        pytest.fail(f"{LINT_IMPORTS} is missing: install the test extra (pip install -e '.[test]')")
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"],  # reads cwd/pyproject.toml
        cwd=cwd, capture_output=True, text=True, env={"PYTHONPATH": str(cwd), "PATH": "/usr/bin:/bin"}, check=False,
    )


def test_the_package_keeps_its_layers():
    proc = _lint(ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    verdicts = _verdicts(proc.stdout)
    assert len(verdicts["KEPT"]) == 3 and not verdicts["BROKEN"], proc.stdout


@pytest.mark.parametrize(
    ("module", "planted", "broken"),
    [
        # a lower layer importing a higher one (geometry -> scripts)
        ("geometry/__init__.py", "import hclm_lerobot.scripts._cli\n", "Layers"),
        # a plugin importing another plugin (teleoperators -> robots)
        ("teleoperators/__init__.py", "import hclm_lerobot.robots\n", "independent"),
        # a cycle inside one layer (wbc.kinematics <-> wbc.qp), hidden in a function
        ("wbc/kinematics.py", "def _cycle():\n    import hclm_lerobot.wbc.qp\n", "cycles"),
    ],
)
def test_a_planted_violation_breaks_the_contract(tmp_path, module, planted, broken):
    """The same contract on a copy of the package with one bad import: lint-imports fails, naming it."""
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    shutil.copytree(ROOT / "hclm_lerobot", tmp_path / "hclm_lerobot", ignore=shutil.ignore_patterns("__pycache__"))
    target = tmp_path / "hclm_lerobot" / module
    target.write_text(target.read_text() + "\n" + planted)
    if broken == "cycles":  # the other half of the cycle
        qp = tmp_path / "hclm_lerobot" / "wbc" / "qp.py"
        qp.write_text(qp.read_text() + "\nimport hclm_lerobot.wbc.kinematics  # noqa\n")
    proc = _lint(tmp_path)
    assert proc.returncode != 0, proc.stdout
    assert broken in " ".join(_verdicts(proc.stdout)["BROKEN"]), proc.stdout


def _verdicts(stdout: str) -> dict[str, list[str]]:
    """lint-imports' summary: contract names by verdict (names may wrap over lines)."""
    summary = stdout.split("Analyzed", 1)[1].split("Contracts:", 1)[0]
    text = " ".join(summary.split("\n")[2:])
    verdicts: dict[str, list[str]] = {"KEPT": [], "BROKEN": []}
    for name, verdict in re.findall(r"\s*(.+?) (KEPT|BROKEN)", text):
        verdicts[verdict].append(name)
    return verdicts
