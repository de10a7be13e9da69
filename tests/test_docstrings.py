"""Every public module, class, function, method and property has a numpydoc docstring.

The rule, checked for each public object of ``dvbase``, ``davincinet`` and ``benchmarks``
(public: no part of its dotted name starts with ``_``; defined in the module that holds
it, not imported):

1. It has a docstring whose first line is a summary. A method without one of its own
   may inherit its base class's docstring for the same name (``inspect.getdoc``), as
   Sphinx and ``help()`` show it.
2. Section headers are numpydoc ones (``Parameters``, ``Returns``, ...), underlined
   with dashes.
3. A function or method with two or more parameters (``self`` and ``cls`` aside) has
   a ``Parameters`` section; a class whose constructor has two or more documents them
   under ``Parameters`` or, for dataclasses, ``Attributes``. A one-parameter function
   may say what its argument is in the summary.
4. A ``Parameters`` section names only parameters that exist, and, when the function
   has one, every parameter (``*args`` / ``**kwargs`` may be left out).
5. Arrays carry shapes: a parameter annotated as an array (``np.ndarray``, ``NDArray``,
   ``ArrayLike``, ``torch.Tensor``) is documented with a shape; a function or property
   annotated to return one states the shape in ``Returns`` (or, without that section,
   in its summary); and every documented parameter, return value or attribute whose
   type is an array gives its shape. A shape is written ``shape (N, H, r)``, or as a
   tuple of dimensions such as ``(T, K)`` or ``(T,)``.
"""

from __future__ import annotations

import functools
import importlib
import inspect
import pkgutil
import re

import pytest

PACKAGES = ("dvbase", "davincinet", "benchmarks")

SECTIONS = {
    "Parameters", "Returns", "Yields", "Receives", "Other Parameters", "Raises", "Warns",
    "Warnings", "See Also", "Notes", "References", "Examples", "Attributes", "Methods",
}
ARRAY_ANNOTATION = re.compile(r"\b(ndarray|NDArray|ArrayLike|Tensor)\b")
ARRAY_TYPE = re.compile(r"\b(ndarray|array_like|array|NDArray|ArrayLike|Tensor|tensor)\b")
DIM = r"[\w.*+\-/' ]{1,24}"
ENTRY_NAME = re.compile(r"\*{0,2}\w+(\s*,\s*\*{0,2}\w+)*")
SHAPE = re.compile(rf"\bshape\b|\(\s*{DIM}\s*,\s*(?:{DIM}(?:\s*,\s*{DIM})*)?\s*\)")


def _modules():
    for pkg_name in PACKAGES:
        pkg = importlib.import_module(pkg_name)
        yield pkg
        for info in pkgutil.walk_packages(pkg.__path__, pkg_name + "."):
            if any(part.startswith("_") for part in info.name.split(".")):
                continue
            yield importlib.import_module(info.name)


def _own_members(mod):
    """Public classes and functions defined in ``mod``, with public methods/properties."""
    for name, obj in sorted(vars(mod).items()):
        if name.startswith("_") or getattr(obj, "__module__", None) != mod.__name__:
            continue
        if inspect.isfunction(obj):
            yield f"{mod.__name__}.{name}", "function", obj, None
        elif inspect.isclass(obj):
            yield f"{mod.__name__}.{name}", "class", obj, None
            for mname, member in vars(obj).items():
                if mname.startswith("_"):
                    continue
                if isinstance(member, (staticmethod, classmethod)):
                    member = member.__func__
                if isinstance(member, (property, functools.cached_property)):
                    yield f"{mod.__name__}.{name}.{mname}", "property", member, obj
                elif inspect.isfunction(member):
                    yield f"{mod.__name__}.{name}.{mname}", "method", member, obj


def public_objects() -> list[tuple[str, str, object, type | None]]:
    """``(qualified name, kind, object, owning class)`` of every public object."""
    out = []
    for mod in _modules():
        out.append((mod.__name__, "module", mod, None))
        out.extend(_own_members(mod))
    return out


def sections(doc: str) -> dict[str, list[str]]:
    """Numpydoc sections of a cleaned docstring: header -> its lines ("" = summary)."""
    lines = doc.splitlines()
    out = {"": []}
    current = ""
    i = 0
    while i < len(lines):
        line = lines[i]
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        if line.strip() and re.fullmatch(r"-{3,}", nxt.strip()) and len(nxt.strip()) == len(line.strip()):
            current = line.strip()
            out[current] = []
            i += 2
            continue
        out[current].append(line)
        i += 1
    return out


def entries(lines: list[str], bare_types: bool = False) -> list[tuple[str, str, str]]:
    """``(names, type, description)`` of each entry of a Parameters-like section.

    An entry starts at an unindented ``name : type`` or bare ``name`` line (or, with
    ``bare_types``, as in Returns and Yields, any unindented line: a bare type);
    unindented prose in a section continues the previous entry.
    """
    out = []
    for line in lines:
        name, _, typ = line.partition(" : ")
        if not typ and name.rstrip().endswith(" :"):
            name = name.rstrip()[:-2]  # "a, b :" (an entry whose type is left out)
        if line and not line[0].isspace() and (typ or bare_types or ENTRY_NAME.fullmatch(name.strip())):
            out.append([name.strip(), typ.strip(), ""])
        elif out:
            out[-1][2] += " " + line.strip()
    return [tuple(e) for e in out]


def _entry_names(entry_name: str) -> list[str]:
    """``"x, y"`` or ``"*args"`` as the bare names."""
    return [n.strip().lstrip("*") for n in entry_name.split(",") if n.strip()]


def _signature_params(func) -> tuple[list[str], list[str], dict]:
    """Named parameters (self/cls dropped), the variadic ones, and annotations."""
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return [], [], {}
    named, variadic, ann = [], [], {}
    for i, (name, p) in enumerate(sig.parameters.items()):
        if i == 0 and name in ("self", "cls"):
            continue
        if name.startswith("_"):
            continue  # a private parameter (internal use) need not be documented
        if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            variadic.append(name)
        else:
            named.append(name)
        ann[name] = p.annotation
    ann["return"] = sig.return_annotation
    return named, variadic, ann


def _is_array(annotation) -> bool:
    if annotation is inspect.Parameter.empty:
        return False
    text = annotation if isinstance(annotation, str) else str(annotation)
    if "Callable" in text:
        return False  # a function returning an array is not an array
    return bool(ARRAY_ANNOTATION.search(text))


def _getter(prop):
    """The function behind a property or a cached_property."""
    return prop.fget if isinstance(prop, property) else prop.func


def _docstring(kind, obj, owner) -> str | None:
    if kind == "property":
        getter = _getter(obj)
        return inspect.cleandoc(getter.__doc__) if getter.__doc__ else None
    if kind == "method":
        name = obj.__name__
        return inspect.getdoc(getattr(owner, name))  # inherits the base class's docstring
    if kind == "class":
        return inspect.cleandoc(obj.__doc__) if obj.__doc__ else None
    return inspect.getdoc(obj)


def _check_shapes(secs: dict, problems: list):
    for header in ("Parameters", "Other Parameters", "Returns", "Yields", "Attributes"):
        for name, typ, desc in entries(secs.get(header, []), bare_types=header in ("Returns", "Yields")):
            # a Returns entry may be just a type
            text = f"{name} : {typ} {desc}" if typ else f"{name} {desc}"
            kind_text = typ if typ else name
            if ARRAY_TYPE.search(kind_text) and not SHAPE.search(text):
                problems.append(f"{header} entry {name!r} is an array without a shape")


def check_function(func, doc: str, secs: dict, problems: list, *, what="function"):
    named, variadic, ann = _signature_params(func)
    documented = []
    for header in ("Parameters", "Other Parameters"):
        for name, _, _ in entries(secs.get(header, [])):
            documented += _entry_names(name)
    has_params_section = "Parameters" in secs
    if len(named) >= 2 and not has_params_section:
        problems.append(f"{what} has {len(named)} parameters ({', '.join(named)}) and no Parameters section")
    if has_params_section:
        unknown = [n for n in documented if n not in named + variadic]
        if unknown:
            problems.append(f"Parameters names {unknown} that the signature does not have")
        missing = [n for n in named if n not in documented]
        if missing:
            problems.append(f"Parameters leaves out {missing}")
    for name in named:
        if _is_array(ann.get(name)):
            found = [e for h in ("Parameters", "Other Parameters") for e in entries(secs.get(h, []))
                     if name in _entry_names(e[0])]
            if not found or not SHAPE.search(" ".join(found[0])):
                problems.append(f"array parameter {name!r} is not documented with a shape")
    if _is_array(ann.get("return")):
        documented = [h for h in ("Returns", "Yields") if h in secs]
        where = " ".join(line for h in documented for line in secs[h]) if documented else " ".join(secs[""])
        if not SHAPE.search(where):
            problems.append("returns an array but gives no shape "
                            + (f"in {documented[0]}" if documented else "(no Returns section, none in the summary)"))


def problems_of(qualname: str, kind: str, obj, owner) -> list[str]:
    """Every way the object breaks the rule (empty when it follows it)."""
    doc = obj.__doc__ if kind == "module" else _docstring(kind, obj, owner)
    doc = inspect.cleandoc(doc) if doc else ""
    if not doc.strip():
        return ["no docstring"]
    problems = []
    if not doc.splitlines()[0].strip():
        problems.append("the docstring does not start with a summary line")
    secs = sections(doc)
    bad = [h for h in secs if h and h not in SECTIONS]
    if bad:
        problems.append(f"unknown section header(s) {bad}; numpydoc's are {sorted(SECTIONS)}")
    _check_shapes(secs, problems)
    if kind in ("function", "method"):
        check_function(obj, doc, secs, problems)
    elif kind == "property":
        _, _, ann = _signature_params(_getter(obj))
        if _is_array(ann.get("return")) and not SHAPE.search(doc):
            problems.append("an array property without a shape")
    elif kind == "class":
        init = obj.__dict__.get("__init__")
        if init is None and "__dataclass_fields__" not in obj.__dict__ and not hasattr(obj, "_fields"):
            return problems  # inherits its constructor: documented on the base
        named, variadic, _ = _signature_params(obj)
        documented = []
        for header in ("Parameters", "Attributes", "Other Parameters"):
            for name, _, _ in entries(secs.get(header, [])):
                documented += _entry_names(name)
        if init is not None and init.__doc__:
            init_secs = sections(inspect.cleandoc(init.__doc__))
            for name, _, _ in entries(init_secs.get("Parameters", [])):
                documented += _entry_names(name)
        if len(named) >= 2:
            missing = [n for n in named if n not in documented]
            if missing:
                problems.append(f"constructor parameters {missing} are not documented "
                                "(Parameters, or Attributes for a dataclass)")
        if "Parameters" in secs:
            unknown = [n for n, _, _ in entries(secs["Parameters"])
                       for n in _entry_names(n) if n not in named + variadic]
            if unknown:
                problems.append(f"Parameters names {unknown} that the constructor does not have")
    return problems


OBJECTS = public_objects()


def test_the_checker_sees_the_whole_project():
    names = {q for q, *_ in OBJECTS}
    for expected in ("dvbase.data.trial.Trial", "dvbase.kalman.predictors.KalmanPredictor.fit",
                     "davincinet.predictors.DaVinciNetPredictor", "benchmarks.run.suite.run",
                     "davincinet.vision.tracker.InstrumentTracker", "dvbase.data.windows.Windows.kinematics"):
        assert expected in names
    assert len(OBJECTS) > 400


def test_the_checker_catches_each_kind_of_gap():
    import numpy as np

    def no_doc(a, b):
        pass

    def no_params(a, b):
        """Add two things."""

    def stale(a, b):
        """Add.

        Parameters
        ----------
        a : int
        c : int
        """

    def no_shape(x: np.ndarray) -> np.ndarray:
        """Double it.

        Parameters
        ----------
        x : ndarray
            The values.

        Returns
        -------
        ndarray
        """

    def good(x: np.ndarray, k: int = 2) -> np.ndarray:
        """Multiply each row.

        Parameters
        ----------
        x : ndarray, shape (N, d)
        k : int, default 2

        Returns
        -------
        ndarray, shape (N, d)
        """

    def bad_header(a):
        """Do.

        Parameter
        ---------
        a : int
        """

    assert problems_of("t.no_doc", "function", no_doc, None) == ["no docstring"]
    assert "no Parameters section" in problems_of("t.no_params", "function", no_params, None)[0]
    assert any("does not have" in p for p in problems_of("t.stale", "function", stale, None))
    assert any("leaves out ['b']" in p for p in problems_of("t.stale", "function", stale, None))
    shape_problems = problems_of("t.no_shape", "function", no_shape, None)
    assert any("array parameter 'x'" in p for p in shape_problems)
    assert any("returns an array" in p for p in shape_problems)
    assert problems_of("t.good", "function", good, None) == []
    assert any("unknown section" in p for p in problems_of("t.bad_header", "function", bad_header, None))


@pytest.mark.parametrize("qualname, kind, obj, owner", [pytest.param(*o, id=o[0]) for o in OBJECTS])
def test_numpydoc_docstring(qualname, kind, obj, owner):
    problems = problems_of(qualname, kind, obj, owner)
    assert not problems, f"{qualname} ({kind}): " + "; ".join(problems)
