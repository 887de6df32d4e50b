"""One error root: every exception class twmr defines derives from ``twmr.TwmrError``, and the
classes that were ``ValueError``s or ``RuntimeError``s still are."""

from __future__ import annotations

import ast
import importlib
import pkgutil
import types
from pathlib import Path

import pytest
import twmr
from twmr import _core, calibrate, design, host, robotfile, runlog, runtime, scenario
from twmr.errors import SourcedValueError, TwmrError
from twmr.link import LinkBudgetError, LinkError


def twmr_modules() -> list[types.ModuleType]:
    """``twmr`` and every module under it, imported."""
    names = [m.name for m in pkgutil.walk_packages(twmr.__path__, "twmr.")]
    return [twmr, *(importlib.import_module(n) for n in names)]


def exception_classes(modules: list[types.ModuleType]) -> dict[str, type[BaseException]]:
    """Every exception class the modules define (``__module__`` in twmr, or the extension's
    ``_core``), by ``module.qualname``, also those nested in classes."""
    out: dict[str, type[BaseException]] = {}

    def visit(namespace: dict[str, object]) -> None:
        for obj in namespace.values():
            if not isinstance(obj, type) or obj.__module__.split(".")[0] not in ("twmr", "_core"):
                continue
            if issubclass(obj, BaseException):
                out[f"{obj.__module__}.{obj.__qualname__}"] = obj
            if f"{obj.__module__}.{obj.__qualname__}" not in seen:
                seen.add(f"{obj.__module__}.{obj.__qualname__}")
                visit(dict(vars(obj)))

    seen: set[str] = set()
    for m in modules:
        visit(dict(vars(m)))
    return out


def without_root(classes: dict[str, type[BaseException]]) -> list[str]:
    return sorted(n for n, c in classes.items() if not issubclass(c, TwmrError))


def test_every_twmr_exception_derives_from_twmr_error() -> None:
    classes = exception_classes(twmr_modules())
    # the collection sees the package's errors, from every corner
    for cls in (
        scenario.ScenarioError,
        robotfile.RobotFileError,
        design.UnstableGainsError,
        LinkError,
        runtime.HandshakeError,
        host.PortBusyError,
        host.StopRequested,
        calibrate.CalibrationRefused,
        runlog.RunLogError,
        _core.ConfigError,
    ):
        assert classes[f"{cls.__module__}.{cls.__qualname__}"] is cls
    assert without_root(classes) == []
    # the extension's own error is both (made at import from the Python root)
    assert issubclass(_core.ConfigError, ValueError)
    assert _core.ConfigError.__module__ == "twmr._core"


def test_every_class_statement_that_looks_like_an_error_is_seen() -> None:
    """A class the import-time walk cannot reach (e.g. defined inside a function) would escape
    the check above; there is none: every ``class X(...Error/Exception...)`` in the sources is
    one it collected."""
    seen = {n.rsplit(".", 1)[1] for n in exception_classes(twmr_modules())}
    root = Path(twmr.__file__).parent
    statements = set()
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ClassDef) and any(
                ast.unparse(b).endswith(("Error", "Exception", "Refused", "Fault", "Requested"))
                for b in node.bases
            ):
                statements.add(node.name)
    assert {"ScenarioError", "StopRequested", "_Invalid"} <= statements
    assert statements - seen == set()


def test_the_check_catches_an_error_class_that_forgets_the_root() -> None:
    module = types.ModuleType("twmr.new_module")
    exec(
        "import twmr\n"
        "class Forgot(ValueError): pass\n"
        "class Kept(twmr.TwmrError, ValueError): pass\n"
        "class Holder:\n"
        "    class Nested(RuntimeError): pass\n",
        module.__dict__,
    )
    assert without_root(exception_classes([module])) == [
        "twmr.new_module.Forgot",
        "twmr.new_module.Holder.Nested",
    ]


@pytest.mark.parametrize(
    "cls,builtin",
    [
        (SourcedValueError, ValueError),
        (scenario.ScenarioError, ValueError),
        (robotfile.RobotFileError, ValueError),
        (design.DesignError, ValueError),
        (design.UnstableGainsError, ValueError),
        (runlog.RunLogError, ValueError),
        (LinkBudgetError, ValueError),
        (LinkError, RuntimeError),
        (runtime.HandshakeError, RuntimeError),
        (host.PortBusyError, RuntimeError),
    ],
)
def test_the_old_builtin_bases_are_kept(cls: type[Exception], builtin: type[Exception]) -> None:
    assert issubclass(cls, TwmrError) and issubclass(cls, builtin)


def test_one_except_catches_what_twmr_raises(tmp_path: Path) -> None:
    assert twmr.TwmrError is TwmrError
    with pytest.raises(TwmrError):
        scenario.load("no-such-preset")
    with pytest.raises(TwmrError):
        design.lqr(design.RobotModel(), [1.0, 1.0, 1.0], 1.0)
    with pytest.raises(TwmrError):
        runlog.read_log(tmp_path / "none.mcap")
    with pytest.raises(TwmrError):
        host.PortLock(str(tmp_path / "no-such-port"))
