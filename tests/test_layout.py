"""The package's layout: no import cycles, and every public name users' scripts rely on still works."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np

import particleviz
import particleviz as pv

PKG = Path(particleviz.__file__).parent


def _sources() -> dict[Path, str]:
    """The package's modules and their text, read once. A scene file another test drops into
    ``particleviz/scenes/`` for a moment (test_extending's ``drizzle.py``, on the other worker) may be
    gone between the listing and the read: it is left out, not a failure."""
    out = {}
    for path in sorted(PKG.rglob("*.py")):
        if "__pycache__" in path.parts:
            continue
        try:
            out[path] = path.read_text()
        except FileNotFoundError:
            continue
    return out


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _is_type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def _imports(path: Path, modules: set[str], text: str) -> set[str]:
    """Modules of the package that ``path`` imports, at import time or inside functions (imports under
    ``if TYPE_CHECKING`` excepted: they never run)."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    tree = ast.parse(text)
    skipped = {id(sub) for node in ast.walk(tree) if _is_type_checking(node) for sub in ast.walk(node)}
    out: set[str] = set()
    for sub in ast.walk(tree):
        if id(sub) in skipped:
            continue
        if isinstance(sub, ast.Import):
            out |= {a.name for a in sub.names if a.name in modules}
        elif isinstance(sub, ast.ImportFrom):
            if sub.level:
                base = package.rsplit(".", sub.level - 1)[0] if sub.level > 1 else package
                target = f"{base}.{sub.module}" if sub.module else base
            else:
                target = sub.module or ""
            for alias in sub.names:
                if f"{target}.{alias.name}" in modules:
                    out.add(f"{target}.{alias.name}")
                elif target in modules:
                    out.add(target)
    out.discard(name)
    return out


def _graph() -> dict[str, set[str]]:
    files = _sources()
    modules = {_module_name(p) for p in files}
    graph = {_module_name(p): _imports(p, modules, text) for p, text in files.items()}
    # a package's __init__ importing its own submodules is how packages work, not a cycle
    for mod, deps in graph.items():
        graph[mod] = {d for d in deps if not (d.startswith(mod + ".") and (PKG.parent / mod.replace(".", "/")
                                                                             / "__init__.py").exists())}
    return graph


def _closure(graph: dict[str, set[str]], start: str) -> set[str]:
    seen: set[str] = set()
    todo = [start]
    while todo:
        m = todo.pop()
        for d in graph.get(m, ()):
            if d not in seen:
                seen.add(d)
                todo.append(d)
    return seen


def test_no_import_cycles_in_the_package():
    graph = _graph()
    state: dict[str, int] = {}
    stack: list[str] = []
    cycles: list[list[str]] = []

    def visit(m: str) -> None:
        state[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if state.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in state:
                visit(d)
        stack.pop()
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m)
    assert not cycles, "import cycles: " + "; ".join(" -> ".join(c) for c in cycles)
    # the plain records and the integrator contract sit at the bottom
    assert graph["particleviz.records"] == set()
    assert graph["particleviz.integrators.base"] == {"particleviz.records"}
    assert _closure(graph, "particleviz.kernels") <= {m for m in graph if m.startswith("particleviz.kernels")}


def test_the_layers_below_the_simulation_never_import_it_nor_the_recording_nor_the_cli():
    graph = _graph()
    core = _closure(graph, "particleviz.simulation")
    upper = ("particleviz.simulation", "particleviz.record", "particleviz.cli", "particleviz.bench",
             "particleviz.shots", "particleviz.sweep")
    assert "particleviz.system" in core and "particleviz.compiled_run" in core  # the test reads the code
    def above(d: str) -> bool:
        return any(d == u or d.startswith(u + ".") for u in upper)

    wrong = {m: sorted(d for d in graph[m] if above(d)) for m in core}
    assert not {m: d for m, d in wrong.items() if d}, wrong


#: a NamedTuple's public methods, underscored only to keep them apart from its fields
_NAMEDTUPLE_API = {"_replace", "_asdict", "_fields", "_make", "_field_defaults"}


#: documented, public functions whose names start with an underscore
_PUBLIC_UNDERSCORED = {"os._exit"}


def _private_reaches(text: str) -> list[tuple[int, str]]:
    """``obj._name`` where ``obj`` is not ``self``/``cls``: another object's (or module's) private field."""
    out = []
    for node in ast.walk(ast.parse(text)):
        if (isinstance(node, ast.Attribute) and node.attr.startswith("_") and node.attr not in _NAMEDTUPLE_API
                and ast.unparse(node) not in _PUBLIC_UNDERSCORED
                and not (node.attr.startswith("__") and node.attr.endswith("__"))
                and not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"))):
            out.append((node.lineno, ast.unparse(node)))
    return out


def test_few_private_fields_are_reached_across_objects_and_each_says_why():
    found = []
    for path, text in _sources().items():
        lines = text.splitlines()
        for lineno, expr in _private_reaches(text):
            line = lines[lineno - 1]
            found.append(f"{path.relative_to(PKG.parent)}:{lineno}: {expr}")
            assert "# private:" in line, f"{found[-1]} has no '# private: <why>' comment on its line"
    assert len(found) <= 10, "\n".join(found)


def test_design_public_api_still_works(tmp_path):
    """Every name of shared/DESIGN.md section 3, exercised."""
    system = pv.ParticleSystem(dim=3)
    x = np.stack([np.linspace(0, 1, 5), np.zeros(5), np.full(5, 1.0)], axis=1)
    idx = system.add_particles(x, velocities=None, masses=1.0, fixed=False)
    system.add_force(pv.Gravity((0.0, 0.0, -9.81)))
    system.add_force(pv.ViscousDrag(k=0.1))
    system.add_force(pv.DampedSprings(np.stack([idx[:-1], idx[1:]], axis=1), stiffness=100.0, damping=1.0,
                                      rest_lengths=None))
    system.add_force(pv.ForceField(lambda x, v, t: np.zeros_like(x)))
    system.add_collider(pv.Plane(point=(0, 0, 0), normal=(0, 0, 1), restitution=0.5, friction=0.0))
    system.add_collider(pv.Sphere(center=(5, 0, 0), radius=0.5, inside=False))
    system.add_collider(pv.Box(lower=(4, 4, 0), upper=(5, 5, 1), inside=False))
    assert system.positions.shape == system.velocities.shape == (5, 3)
    assert system.masses.shape == (5,)
    y = system.get_state()
    system.set_state(y)
    assert system.derivative().shape == y.shape and isinstance(system.time, float)
    e = system.kinetic_energy() + system.potential_energy()
    for name in ["euler", "symplectic_euler", "midpoint", "rk4", "verlet", "implicit_euler", "rk45"]:
        assert name in pv.INTEGRATORS
    sim = pv.Simulation(system, integrator="rk4", dt=1e-3)
    assert isinstance(pv.Simulation(system, integrator=pv.RK4(), dt=1e-3).integrator, pv.RK4)
    sim.run(steps=10)
    sim.step()
    rrd = tmp_path / "a.rrd"
    sim.run(duration=0.01, sinks=[pv.record.RerunSink(rrd), pv.record.McapSink(tmp_path / "a.mcap")], every=2)
    assert issubclass(pv.StabilityError, RuntimeError)
    assert pv.record.ViserSink is not None
    assert len(pv.record.load_recording(rrd)[1]) == 6
    assert np.isfinite(e)
    mask = system.positions[:, 0] > 0.5
    system.set_fixed(mask)  # boolean masks of length N are accepted wherever indices are
    assert np.array_equal(system.fixed, mask)
