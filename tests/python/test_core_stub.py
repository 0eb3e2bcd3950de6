"""The type stub of the extension (python/lensmc/_core.pyi) against the module itself.

Every public name of ``lensmc._core`` (module level, and each class's own attributes,
methods and properties) must be declared in the stub, and the stub must declare nothing the
module lacks. After a change to the bindings, ``make stubs`` regenerates the stub.
"""

import ast
import inspect
from pathlib import Path

import pytest

from lensmc import _core

STUB = Path(__file__).resolve().parents[2] / "python" / "lensmc" / "_core.pyi"
REGENERATE = "the stub is out of date: run `make stubs` after building the extension"


def public(names):
    return {name for name in names if not name.startswith("_")}


def declared(body):
    """Names a stub body (module or class) declares: classes, functions, annotated or
    assigned attributes."""
    names = set()
    for node in body:
        if isinstance(node, (ast.ClassDef, ast.FunctionDef)):
            names.add(node.name)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, ast.Assign):
            names.update(t.id for t in node.targets if isinstance(t, ast.Name))
    return names


@pytest.fixture(scope="module")
def stub():
    return ast.parse(STUB.read_text())


def stub_classes(stub):
    return {node.name: node for node in stub.body if isinstance(node, ast.ClassDef)}


def test_module_level_names_match(stub):
    in_module = public(dir(_core)) | {"__version__"}
    in_stub = public(declared(stub.body)) | ({"__version__"} & declared(stub.body))
    assert in_module - in_stub == set(), REGENERATE
    assert in_stub - in_module == set(), REGENERATE


def test_stub_all_lists_the_module_level_names(stub):
    listed = next(ast.literal_eval(node.value) for node in stub.body
                  if isinstance(node, ast.AnnAssign) and node.target.id == "__all__")
    assert set(listed) == public(dir(_core)), REGENERATE


def test_class_members_match(stub):
    classes = stub_classes(stub)
    runtime = {name: value for name, value in vars(_core).items()
               if inspect.isclass(value) and not name.startswith("_")}
    assert set(classes) == set(runtime), REGENERATE
    for name, cls in runtime.items():
        in_module = public(vars(cls))
        in_stub = public(declared(classes[name].body))
        assert in_module - in_stub == set(), f"{name}: {REGENERATE}"
        assert in_stub - in_module == set(), f"{name}: {REGENERATE}"


def test_the_checks_see_every_bound_class_and_member(stub):
    """Guard against a vacuous comparison: the bindings' main classes and some of their
    members are there on both sides."""
    classes = stub_classes(stub)
    for name in ("TemplateBank", "PSFConvolver", "GalaxyRenderer", "MeasureConfig",
                 "SamplerConfig", "Likelihood"):
        assert name in classes and hasattr(_core, name)
    assert {"burn_in", "samples"} <= declared(classes["SamplerConfig"].body)
    assert {"render", "stamp_size"} <= declared(classes["GalaxyRenderer"].body)
    assert "measure_group" in declared(stub.body)
