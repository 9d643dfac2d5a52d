"""swarmrt as a newcomer installs it: the wheel in a fresh venv, run from an empty directory, no checkout in sight.

Dependencies come from the package registry (through pip's cache) once, into a wheelhouse
kept in pytest's cache; later runs install from it without asking the index.
"""

from __future__ import annotations

import csv
import hashlib
import os
import shutil
import signal
import subprocess
import sys
import tomllib
import venv
import zipfile
from email.parser import Parser
from pathlib import Path

import pytest
import tomli_w

from swarmrt.drivers.live.session import free_loopback_port

CHECKOUT = Path(__file__).resolve().parent.parent
PIP = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
DEADLINE = 240  # s for any one step, generous for a loaded machine


def _wheelhouse(wheel: Path, cache: pytest.Cache | None, scratch: Path, env: dict[str, str]) -> Path:
    """A folder with every dependency's wheel, downloaded once per set of requirements (each run without a pytest cache)."""
    with zipfile.ZipFile(wheel) as archive:
        [metadata] = [name for name in archive.namelist() if name.endswith(".dist-info/METADATA")]
        requires = Parser().parsestr(archive.read(metadata).decode()).get_all("Requires-Dist") or []
    key = hashlib.sha256(f"{sys.version_info[:2]} {sorted(requires)}".encode()).hexdigest()[:16]
    house = cache.mkdir(f"wheelhouse-{key}") if cache is not None else scratch / "wheelhouse"
    house.mkdir(exist_ok=True)
    if not (house / "complete").exists():
        subprocess.run([*PIP, "download", "-d", str(house), *requires], check=True, timeout=DEADLINE, env=env)
        (house / "complete").touch()
    return house


def _run(command: list[str], cwd: Path, env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    result = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True, timeout=DEADLINE)
    assert result.returncode == 0, f"{command} exited {result.returncode}:\n{result.stdout}\n{result.stderr}"
    return result


def _tiny(spec_text: str) -> dict:
    """A built-in spec cut to one combination, one seed and one second: the same file a user edits."""
    spec = tomllib.loads(spec_text)
    spec["sweep"] = {key: value for key, value in spec["sweep"].items() if key != "exclude"} | {"seeds": 1}
    spec["grid"] = {axis: values[:1] for axis, values in spec["grid"].items()}
    spec["run"]["duration"] = 1.0
    return spec


@pytest.mark.slow
@pytest.mark.timeout(900)  # ~90 s on an idle 2-core machine; building and unpacking 1 GB is slow under load
def test_the_wheel_runs_demo_sweep_and_hub_from_an_empty_directory(tmp_path: Path, pytestconfig: pytest.Config) -> None:
    # Nothing from the checkout may leak in: build from a copy of what the sdist holds, run without PYTHONPATH.
    # PYTHONDONTWRITEBYTECODE (set on some CI machines) would make every command below compile
    # numpy, scipy and the rest from source again: the venv is this test's own, so let it cache them.
    env = {key: value for key, value in os.environ.items() if key not in {"PYTHONPATH", "VIRTUAL_ENV", "PYTHONDONTWRITEBYTECODE"}}
    source = tmp_path / "source"
    shutil.copytree(CHECKOUT / "swarmrt", source / "swarmrt", ignore=shutil.ignore_patterns("__pycache__"))
    for name in ("pyproject.toml", "README.md", "LICENSE"):
        shutil.copy(CHECKOUT / name, source)
    subprocess.run([*PIP, "wheel", "--no-deps", "-w", str(tmp_path / "dist"), str(source)], check=True, timeout=DEADLINE,
                   env=env, capture_output=True)
    [wheel] = (tmp_path / "dist").glob("swarmrt-*.whl")
    environment = tmp_path / "venv"
    venv.create(environment, with_pip=False)  # the outer pip installs into it (pip --python): no pip of its own needed
    python = environment / "bin" / "python"
    subprocess.run([*PIP, "--python", str(python), "install", "--no-compile", "--no-index",
                    "--find-links", str(_wheelhouse(wheel, getattr(pytestconfig, "cache", None), tmp_path, env)), str(wheel)], check=True, timeout=DEADLINE, env=env)

    work = tmp_path / "empty"
    work.mkdir()
    env["PATH"] = f"{environment / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    located = _run([str(python), "-c", "import swarmrt; print(swarmrt.__file__)"], work, env).stdout.strip()
    assert Path(located).is_relative_to(environment), located
    swarmrt = str(environment / "bin" / "swarmrt")

    # A lockstep run of a bundled script first: it also compiles the modules every live process imports
    # once (pip ran with --no-compile), instead of seven processes compiling them at once in the demo.
    simulated = _run([swarmrt, "sim", "connectivity", "--config", "demo", "--duration", "0.5"], work, env).stdout
    assert "6 robots" in simulated

    listed = _run([swarmrt, "sweep", "--list"], work, env).stdout
    assert {"paper-delay", "ablation-delay", "paper-coverage"} <= {line.split()[0] for line in listed.splitlines()}
    (work / "mine.toml").write_text(tomli_w.dumps(_tiny(_run([swarmrt, "sweep", "--show", "paper-delay"], work, env).stdout)))
    _run([swarmrt, "sweep", "mine.toml", "--out", "sweep", "--workers", "1"], work, env)
    with open(work / "sweep" / "runs.csv") as runs:
        [run] = list(csv.DictReader(runs))
    assert float(run["lambda2_min"]) > 0 and run["script_errors"] == "0"

    hub = subprocess.Popen([swarmrt, "hub", "--config", "lab", "--listen", f"tcp/127.0.0.1:{free_loopback_port()}"],
                           cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        started = any("listening on tcp/127.0.0.1:" in line for line in hub.stderr)  # reads until that line, or the end
        assert started, "the hub never said it listens"
        hub.send_signal(signal.SIGINT)
        out, _ = hub.communicate(timeout=DEADLINE)
    finally:
        hub.kill()
        hub.wait()
    assert hub.returncode == 0 and "packets_in" in out

    # Without --out: no recording server, only the swarm (the recording has its own tests).
    demo = _run([swarmrt, "demo", "--duration", "2", "--listen", f"tcp/127.0.0.1:{free_loopback_port()}"], work, env).stdout
    summary = dict(line.split(maxsplit=1) for line in demo.splitlines() if line.startswith("  "))
    assert summary["robots"] == "6" and summary["live_robots_reported"] == "6" and summary["script_errors"] == "0"
    # The demo config starts inside the safe set (lambda2 >= 0.2) with epsilon = 0.1, as the README says.
    assert float(summary["lambda2_min"]) >= 0.1
