"""The pytest plugin as a user gets it: docs/testing.md's example under pytest in a new venv into which quadsil is
pip-installed (non-editable, the entry point from the install's metadata); and the plugin's option rules in-process.

What the venv test proves and what it does not: docs/testing.md#how-the-suite-tests-the-plugin.
"""

import os
import re
import shutil
import subprocess
import sys
import sysconfig
import textwrap
import time
from pathlib import Path
from xml.etree import ElementTree

import pytest

from quadsil import pytest_plugin as plug

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("autopilot", "simulator", "quadsil", "quadsil_common", "quadsil_lab", "gcs_scripts")
NUMBA_CACHE = (".nbi", ".nbc")

# A vehicle that cannot start (the simulator refuses its arguments before its heavy imports: a failure that costs
# ~1 s, not a second flight): an ERROR at setup whose report must carry the output and whose process must be gone.
FAILING = textwrap.dedent(
    """
    import pytest

    @pytest.mark.quadsil(sim_args=["--physics-rate", "-1"])
    def test_bad_simulator_argument(quadsil_vehicle):
        pass
    """
)


def example_from_docs() -> str:
    """The python block after the marker in docs/testing.md (the suite runs what the page shows)."""
    text = (REPO / "docs" / "testing.md").read_text()
    after = text.split("<!-- the suite runs this block as written", 1)[1]
    return re.search(r"```python\n(.*?)```", after, re.S).group(1)


def _copy_sources(dst: Path) -> None:
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, dst / name)
    for pkg in PACKAGES:
        shutil.copytree(REPO / pkg, dst / pkg, ignore=ignore)


def _reuse_numba_cache(site: Path) -> int:
    """Copy the working tree's numba cache into the install; numba checks each source's mtime and size, so the
    installed copies of identical sources get the working tree's mtimes. The number of cache files copied."""
    n = 0
    for pkg in PACKAGES:
        for src in (REPO / pkg).rglob("*.py"):
            dst = site / src.relative_to(REPO)
            if dst.exists() and dst.read_bytes() == src.read_bytes():
                st = src.stat()
                os.utime(dst, ns=(st.st_atime_ns, st.st_mtime_ns))
        for cached in (REPO / pkg).rglob("__pycache__/*"):
            if cached.suffix in NUMBA_CACHE or cached.name == "numba-sources.sha1":
                target = site / cached.relative_to(REPO)
                target.parent.mkdir(exist_ok=True)
                shutil.copy2(cached, target)
                n += 1
    return n


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _run(cmd, timeout_s, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, **kw)


@pytest.fixture(scope="module")
def user_venv(tmp_path_factory):
    """A venv with quadsil pip-installed from a copy of the sources; its python and site-packages."""
    root = tmp_path_factory.mktemp("user")
    venv = root / "venv"
    base_python = Path(sys.base_prefix) / "bin" / "python3"
    _run([str(base_python), "-m", "venv", "--without-pip", str(venv)], 60).check_returncode()
    python = venv / "bin" / "python"
    site = Path(_run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], 30)
                .stdout.strip())
    deps = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}  # the suite's .venv
    (site / "zz-suite-dependencies.pth").write_text("\n".join(sorted(deps)) + "\n")
    src = root / "src"
    src.mkdir()
    _copy_sources(src)
    pip = _run([sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "--no-deps",
                "--no-build-isolation", "--no-index", str(src)], 180)
    assert pip.returncode == 0, pip.stdout + pip.stderr
    assert _reuse_numba_cache(site) > 0
    return python, site


@pytest.mark.slow
def test_install_registers_the_entry_point_from_its_own_metadata(user_venv):
    python, site = user_venv
    probe = ("import importlib.metadata as m, quadsil.pytest_plugin as p; d = m.distribution('quadsil'); "
             "print(d.locate_file('')); print(p.__file__); "
             "print([e.value for e in d.entry_points if e.group == 'pytest11'])")
    out = _run([str(python), "-c", probe], 60, cwd=site.parent)
    assert out.returncode == 0, out.stderr
    dist_dir, module, eps = out.stdout.splitlines()
    assert Path(dist_dir) == site  # the first quadsil distribution found is the installed one, not the editable
    assert Path(module).is_relative_to(site)
    assert eps == "['quadsil.pytest_plugin']"


@pytest.mark.slow
def test_docs_example_passes_under_pytest_in_the_user_venv(user_venv, tmp_path):
    python, site = user_venv
    (tmp_path / "test_takeoff.py").write_text(example_from_docs())
    (tmp_path / "test_failing.py").write_text(FAILING)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST_", "PYTHONPATH", "COV_", "COVERAGE_"))}
    t0 = time.monotonic()
    run = _run([str(python), "-m", "pytest", "-q", "-rA", "-p", "no:cacheprovider", "--quadsil-speed", "0",
                "--junitxml", "report.xml", "test_takeoff.py", "test_failing.py"], 240, cwd=tmp_path, env=env)
    wall_s = time.monotonic() - t0
    out = run.stdout + run.stderr
    assert run.returncode == 1, out  # pytest's "tests failed": the deliberate one
    assert "PASSED test_takeoff.py::test_takeoff_climbs" in out, out
    assert "ERROR test_failing.py::test_bad_simulator_argument" in out, out
    assert "--physics-rate: must be > 0, got -1" in out, out  # the simulator's own words, in the error and report
    sections = re.findall(r"quadsil instance \d+ (sim|autopilot) \(pid (\d+)\) output", out)
    assert [name for name, _ in sections] == ["sim"], out  # the autopilot is started only once the sim is ready
    assert not any(_alive(int(pid)) for _, pid in sections), "the simulator was stopped (it exited)"
    # the pids of every test's vehicles, in the junit report's properties: all gone after the run
    props = {p.get("name"): p.get("value") for p in ElementTree.parse(tmp_path / "report.xml").iter("property")}
    pids = [int(p) for value in props.values() for p in re.findall(r"pid (\d+)", value)]
    assert len(pids) == 3, props  # the example's sim and autopilot, the failing start's sim
    assert not any(_alive(p) for p in pids), props
    print(f"user venv: example + failing start: {wall_s:.1f} s")


# -- in-process: options, instances ----------------------------------------------------------------------


def test_worker_blocks_of_instances_do_not_overlap():
    firsts = [list(zip(range(10), plug.instances(f"gw{k}"), strict=False)) for k in range(19)]
    blocks = [{i for _, i in f} for f in firsts]
    assert blocks[0] == set(range(10)) and blocks[3] == set(range(30, 40))
    assert all(a.isdisjoint(b) for i, a in enumerate(blocks) for b in blocks[i + 1:])
    assert max(max(b) for b in blocks) <= plug.MAX_INSTANCE  # the autopilot accepts 0..200
    assert plug.worker_index("") == 0 and plug.worker_index("master") == 0 and plug.worker_index("gw7") == 7


def test_options_merge_and_refuse_unknown_names():
    o = plug.VehicleOptions().merged({"seed": 3, "sim_args": ["--gps-rate", 5]})
    assert (o.seed, o.scenario, o.sim_args) == (3, "ground", ("--gps-rate", "5"))
    with pytest.raises(pytest.UsageError, match=r"unknown vehicle option\(s\) \['sede'\]; known: .*'seed'"):
        o.merged({"sede": 1})
    with pytest.raises(pytest.UsageError, match="speed must be a finite number >= 0"):
        o.merged({"speed": -1})
    with pytest.raises(pytest.UsageError, match="speed must be a finite number >= 0"):
        o.merged({"speed": float("nan")})


class _Config:
    def __init__(self, **opts):
        self.opts = opts

    def getoption(self, name):
        return self.opts.get(name)


def test_speed_and_home_come_from_the_options_else_px4_environment_names(monkeypatch):
    monkeypatch.setenv("PX4_SIM_SPEED_FACTOR", "2.5")
    assert plug.session_options(_Config()).speed == 2.5
    assert plug.session_options(_Config(quadsil_speed=1.0)).speed == 1.0
    monkeypatch.setenv("PX4_SIM_SPEED_FACTOR", "fast")
    with pytest.raises(pytest.UsageError, match=r"PX4_SIM_SPEED_FACTOR must be a number >= 0, got 'fast'"):
        plug.session_options(_Config())
    monkeypatch.delenv("PX4_SIM_SPEED_FACTOR")
    assert plug.session_options(_Config()) == plug.VehicleOptions()
    for name, value in zip(("PX4_HOME_LAT", "PX4_HOME_LON", "PX4_HOME_ALT"), ("1", "2", "3"), strict=True):
        monkeypatch.setenv(name, value)
    assert plug.session_options(_Config()).home == "1,2,3"
    assert plug.session_options(_Config(quadsil_home="4,5,6")).home == "4,5,6"
    with pytest.raises(pytest.UsageError, match=r"home latitude must be in \[-90, 90\] degrees, got 95.0"):
        plug.session_options(_Config(quadsil_home="95,5,6"))
