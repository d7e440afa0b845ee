"""The package's layers (src/nonholo/__init__.py): every import in every module, read from its
source, goes down or stays in its layer; no module reaches for another's private names; the
public namespaces list only what exists; ``import nonholo`` loads no file, figure or
command-line library (no JAX computation)."""

import ast
import importlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

import nonholo

SRC = Path(nonholo.__file__).resolve().parent
#: The rank of each layer: a module imports only from its own rank or below.
RANKS = {
    "_types": 0, "_checks": 0, "_errors": 0, "_malloc": 0, "_programs": 0,
    "_model": 1, "_evaluation": 2, "_analyses": 3, "_files": 4, "_runners": 5,
}  # fmt: skip
NAMESPACES = {"robots", "params", "envelope", "fastest", "sensitivities", "design", "sweep",
              "plotting"}  # fmt: skip
FACADE, CLI, TOP = 6, 7, 8


def _module_name(path: Path) -> str:
    parts = ("nonholo",) + path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _rank(module: str) -> int:
    parts = module.split(".")
    if len(parts) == 1:
        return TOP
    head = parts[1]
    if head in RANKS:
        return RANKS[head]
    if head in NAMESPACES:
        return FACADE
    if head == "cli":
        return CLI
    raise AssertionError(f"{module}: a module outside the layers")


def _imports(path: Path):
    """(line, imported module, imported names) of every import, relative ones resolved."""
    module = _module_name(path)
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name, ()
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            yield node.lineno, target, tuple(a.name for a in node.names)


MODULES = sorted(SRC.rglob("*.py"))


def _is_module(name: str) -> bool:
    return importlib.util.find_spec(name) is not None


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_imports_go_down_and_names_stay_private(path):
    module = _module_name(path)
    here = _rank(module)
    for line, target, names in _imports(path):
        if target != "nonholo" and not target.startswith("nonholo."):
            continue
        where = f"{module}:{line} imports {target}"
        if target == "nonholo":  # `from nonholo import x`: x a namespace or a public name
            assert here == TOP or (here >= FACADE and set(names) <= NAMESPACES), where
            continue
        assert _rank(target) <= here, f"{where}: an import that goes up a layer"
        if here < FACADE:
            assert _rank(target) < FACADE, f"{where}: a layer reaching a public namespace"
        for name in names:
            if name.startswith("_") and not _is_module(f"{target}.{name}"):
                raise AssertionError(f"{where}: the private name {name}")


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(SRC)))
def test_no_private_attribute_of_another_module(path):
    """``compute._duration``-style access through an imported module."""
    tree = ast.parse(path.read_text())
    aliases = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.level or (node.module or "").startswith(
                "nonholo")):  # fmt: skip
            aliases |= {a.asname or a.name for a in node.names}
    for node in ast.walk(tree):
        if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                and node.value.id in aliases and node.attr.startswith("_")
                and not node.attr.startswith("__")):  # fmt: skip
            raise AssertionError(f"{path.name}:{node.lineno}: {node.value.id}.{node.attr}")


def test_the_layers_are_folders():
    folders = {p.name for p in SRC.iterdir() if p.is_dir() and p.name != "__pycache__"}
    assert folders == {k for k, v in RANKS.items() if v > 0}


def test_every_public_name_resolves():
    for name in nonholo.__all__:
        assert getattr(nonholo, name) is not None, name
    for space in NAMESPACES:
        mod = importlib.import_module(f"nonholo.{space}")
        assert mod.__doc__ and mod.__all__, space
        for name in mod.__all__:
            assert hasattr(mod, name), f"nonholo.{space}.{name}"
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        nonholo.nope  # noqa: B018


HEAVY = ("jax", "numpy", "xarray", "zarr", "matplotlib", "pydantic", "rich", "typer",
         "h5netcdf", "diffrax")  # fmt: skip


def test_import_loads_no_file_figure_or_command_library():
    """``import nonholo`` loads none of these (benchmarks/bench_import.py times it) until a
    name that needs them is used; JAX, imported afterwards, computes in float64."""
    probe = (
        f"import os, sys; os.environ.pop('JAX_ENABLE_X64', None); import nonholo; "
        f"print(sorted(m for m in {HEAVY!r} if m in sys.modules)); "
        f"import jax.numpy as jnp; print(jnp.ones(1).dtype)"
    )
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=120, check=True)  # fmt: skip
    assert proc.stdout.split() == ["[]", "float64"], proc.stdout


def test_import_after_jax_enables_float64():
    """Where JAX is imported first, ``import nonholo`` switches its configuration."""
    probe = ("import os; os.environ.pop('JAX_ENABLE_X64', None); import jax, nonholo; "
             "import jax.numpy as jnp; print(jnp.ones(1).dtype)")  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          timeout=120, check=True)  # fmt: skip
    assert proc.stdout.split() == ["float64"], proc.stdout


def test_import_chooses_xlas_cpu_loop_emitters_unless_told_or_too_late():
    """``import nonholo`` adds ``--xla_cpu_use_fusion_emitters=false`` to ``XLA_FLAGS``
    (kept flags first), leaves a flag list that names the option alone, and changes nothing
    once JAX has started its backends (XLA has read its flags then)."""
    probe = (
        "import os, sys; import jax; mode = sys.argv[1]\n"
        "if mode == 'started': jax.numpy.ones(1)\n"
        "import nonholo; print(repr(os.environ.get('XLA_FLAGS')))"
    )
    cases = {"fresh": ("--xla_cpu_enable_fast_math=false",
                       "'--xla_cpu_enable_fast_math=false --xla_cpu_use_fusion_emitters=false'"),
             "told": ("--xla_cpu_use_fusion_emitters=true",
                      "'--xla_cpu_use_fusion_emitters=true'"),
             "started": ("--xla_cpu_enable_fast_math=false",
                         "'--xla_cpu_enable_fast_math=false'")}  # fmt: skip
    for mode, (flags, want) in cases.items():
        env = {**os.environ, "XLA_FLAGS": flags}
        proc = subprocess.run([sys.executable, "-c", probe, mode], capture_output=True,
                              text=True, timeout=120, check=True, env=env)  # fmt: skip
        assert proc.stdout.strip() == want, (mode, proc.stdout, proc.stderr)
