"""A first run that does not wait for numba (particleviz.kernels.interpreted, particleviz.cli.background).

The kernels' Python versions are checked against the compiled kernels on a scene with every built-in
collider, the cache lookup against numba's own cache, and the whole first run of ``particleviz run``
(slow: its background process compiles the rope's kernels from an empty cache) against a second run
that starts from what that process compiled.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import particleviz as pv
from particleviz import kernels
from particleviz.kernels import interpreted
from particleviz.record import load_recording

#: the drop scene, as source: built the same way here and in the child process
SCENE = textwrap.dedent("""
    import numpy as np
    import particleviz as pv

    def drop(integrator):
        system = pv.ParticleSystem(dim=3)
        rng = np.random.default_rng(3)
        system.add_particles(rng.uniform(-1.0, 1.0, (300, 3)) + [0.0, 0.0, 1.4],
                             velocities=rng.normal(0.0, 3.0, (300, 3)), masses=0.1)
        system.add_force(pv.Gravity((0.0, 0.0, -9.81)))
        system.add_force(pv.DampedSprings(np.stack([np.arange(0, 40), np.arange(1, 41)], axis=1),
                                          stiffness=50.0, damping=0.1))
        system.add_collider(pv.Plane(point=(0, 0, 0), normal=(0, 0, 1), restitution=0.5, friction=0.3))
        system.add_collider(pv.Sphere(center=(0, 0, 1), radius=0.5, restitution=0.8, friction=0.2))
        system.add_collider(pv.Box(lower=(0.3, 0.3, 0.0), upper=(0.9, 0.9, 0.6), restitution=0.2,
                                   friction=0.5))
        return pv.Simulation(system, integrator, 1 / 200)
""")

#: the child: every kernel interpreted (an empty cache, a "compiler" that compiles nothing), then the
#: compiler ends and the next kernel call compiles in the process
CHILD = SCENE + textwrap.dedent("""
    import json, subprocess, sys
    from particleviz import kernels
    from particleviz.kernels import interpreted
    from particleviz.kernels.compile_clock import compile_seconds

    never = lambda: subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    background = interpreted.arm(never)
    out = {}
    for integrator in ("symplectic_euler", "verlet"):
        sim = drop(integrator)
        sim.run(steps=40)
        out[integrator] = sim.system.positions.tolist()
    out["calls"], out["compiled"] = background.calls, compile_seconds()
    out["started"] = background.started is not None
    background.process.kill()
    background._done.wait(30)
    y = np.zeros((2, 3, 4))
    kernels.count_nonfinite(y, 4)  # the compiler has ended: this one compiles here
    out["after"] = compile_seconds()
    print(json.dumps(out))
""")


def _drop(integrator: str) -> pv.Simulation:
    namespace: dict = {}
    exec(SCENE, namespace)  # noqa: S102 - the scene's source, shared with the child
    return namespace["drop"](integrator)


def test_kernels_run_as_python_until_compiled_and_agree_with_the_compiled_kernels(tmp_path):
    """With an empty cache and a compiler that compiles nothing, two integrators' runs through a plane,
    a ball, a box and springs run every kernel as Python and compile none; they end where the compiled
    kernels (this process's) end, to rounding. Once the compiler process ends, a kernel compiles."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=env, timeout=600,
                       check=False)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["started"] and out["calls"] >= 4  # chunks of steps, two integrators
    assert out["compiled"] == 0.0
    assert out["after"] > 0.0
    for integrator in ("symplectic_euler", "verlet"):
        sim = _drop(integrator)
        sim.run(steps=40)
        python = np.array(out[integrator])
        assert np.abs(python - sim.system.positions).max() < 1e-9, integrator
        assert np.abs(python - _drop(integrator).system.positions).max() > 0.1  # it moved


def test_the_cache_lookup_sees_what_numba_compiled():
    """``in_cache`` answers from numba's own index: True for a signature this suite compiled (and so
    cached), False for one never compiled. If numba's internals moved it would answer True always."""
    y = np.zeros((2, 3, 4))
    kernels.count_nonfinite(y, 4)
    compiled = kernels.count_nonfinite.serial
    (signature,) = [s for s in compiled.signatures if s[0] == compiled.typeof_pyval(y)]
    assert interpreted.in_cache(compiled, signature)
    compiled.overloads  # noqa: B018 - in memory too, so look at the disk index alone next
    index = compiled._cache._cache_file._load_index()
    assert any(key[0] == signature for key in index)
    never = (compiled.typeof_pyval(np.zeros((2, 2, 2, 2), np.float32)), signature[1])
    assert not interpreted.in_cache(compiled, never)


@pytest.mark.slow
def test_a_first_run_starts_at_once_and_leaves_the_next_run_compiled(tmp_path):
    """``particleviz run rope`` on an empty cache: its kernels run as Python while another process
    compiles them; that process ends by itself, and the same run again then neither interprets nor
    compiles. Both recordings read back complete, with the same positions (to float32)."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PARTICLEVIZ_COMPILE": "background"}
    run = [sys.executable, "-m", "particleviz", "run", "rope", "--set", "links=12", "--steps", "600",
           "--no-progress"]
    first = subprocess.run([*run, "--rrd", str(tmp_path / "first.rrd")], capture_output=True, text=True,
                           env=env, timeout=600, check=False)
    assert first.returncode == 0, first.stderr
    assert "ran as Python" in first.stdout and "compiling kernels" not in first.stdout, first.stdout
    pid = re.search(r"pid (\d+)", first.stdout)
    if pid is not None:  # still compiling when the run ended: it ends by itself
        deadline = time.monotonic() + 300
        while _alive(int(pid.group(1))):
            assert time.monotonic() < deadline, "the compiling process did not end"
            time.sleep(0.5)
    second = subprocess.run([*run, "--rrd", str(tmp_path / "second.rrd")], capture_output=True, text=True,
                            env=env, timeout=600, check=False)
    assert second.returncode == 0, second.stderr
    assert "ran as Python" not in second.stdout and "compiling kernels" not in second.stdout, second.stdout
    (_, a), (_, b) = load_recording(tmp_path / "first.rrd"), load_recording(tmp_path / "second.rrd")
    assert len(a) == len(b) == 201 and a[-1].step == b[-1].step == 600
    assert max(np.abs(fa.positions - fb.positions).max() for fa, fb in zip(a, b, strict=True)) < 1e-5
    assert not list(Path(tmp_path).glob("particleviz-compile-*"))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}").exists() and "Z" not in Path(f"/proc/{pid}/stat").read_text().split()[2]


def test_an_unknown_compile_mode_in_the_environment_is_an_error_naming_it(monkeypatch, tmp_path):
    """``PARTICLEVIZ_COMPILE=soon`` is refused before anything runs, with one line naming the variable."""
    from particleviz.cli import main
    from particleviz.cli.errors import CliError

    monkeypatch.setenv("PARTICLEVIZ_COMPILE", "soon")
    with pytest.raises(CliError, match=r"\$PARTICLEVIZ_COMPILE must be one of background, wait, got 'soon'"):
        from particleviz.cli.parser import build_parser
        from particleviz.cli.run import cmd_run

        cmd_run(build_parser().parse_args(["run", "rope", "--steps", "3", "--rrd", str(tmp_path / "r.rrd")]))
    assert not (tmp_path / "r.rrd").exists()
    assert main(["run", "rope", "--steps", "3", "--rrd", str(tmp_path / "r.rrd")]) == 2


#: a slow interpreted call (here every call: SLOW_CALL = 0) makes the next call wait for the compiling
#: process, then compile in the process: nothing else than numba's own behaviour is left
SLOW_CHILD = textwrap.dedent("""
    import json, subprocess, sys
    import numpy as np
    from particleviz import kernels
    from particleviz.kernels import interpreted
    from particleviz.kernels.compile_clock import compile_seconds

    interpreted.SLOW_CALL = 0.0
    ends = lambda: subprocess.Popen([sys.executable, "-c", "import time; time.sleep(2)"])
    background = interpreted.arm(ends)
    y = np.zeros((2, 3, 4))
    y[1, 2, 3] = np.nan
    first = kernels.count_nonfinite(y, 4)
    before = compile_seconds()
    second = kernels.count_nonfinite(y, 4)
    print(json.dumps({"first": first, "second": second, "calls": background.calls,
                      "waited": background.waited, "before": before, "after": compile_seconds(),
                      "slow": background.slow}))
""")


def test_after_a_slow_interpreted_call_the_run_waits_for_the_compiler_then_compiles(tmp_path):
    """The first call runs as Python (and is "slow"); the second waits for the compiling process to end
    (2 s) and then compiles here. Both count the one non-finite entry."""
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}
    r = subprocess.run([sys.executable, "-c", SLOW_CHILD], capture_output=True, text=True, env=env,
                       timeout=300, check=False)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["first"] == out["second"] == 1
    assert out["calls"] == 1 and out["slow"]
    assert out["waited"] > 1.0
    assert out["before"] == 0.0 and out["after"] > 0.0
