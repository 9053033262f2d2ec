"""Forget where the ImportErrors that simulator packages keep were raised, so that they keep no importer alive.

Some packages keep the ImportError of an optional dependency they lack, to raise an install hint later: shimmy (a
module global, ``GYM_IMPORT_ERROR``, and one ``NotInstallClass`` per missing extra), PyOpenGL (``_IMPORT_ERROR`` when
its accelerator is absent). Each error's traceback holds the frame it was raised in, and that frame its callers
(``f_back``), up to the code that first imported the package: through the backend (its module or its factory) in
``resact_bench.make``, the caller of the first ``make()`` in a process. A frame kept after its function returned keeps
that function's locals, so the first env a process made was never freed: a test's, or a user's ``main()``'s. Its GL
context was then finalized at interpreter exit, after EGL's own exit hook had terminated the display: EGL errors
printed at exit, at times a segmentation fault (exit 139) after every test had passed.

- ``forget_import_error_tracebacks(modules)``: drop the tracebacks of the ImportErrors that ``modules`` keep in their
  globals, or in the attributes of a global object of a class of their own. The errors themselves stay (their
  messages, their install hints); only where they were raised is forgotten.
"""

from __future__ import annotations

from collections.abc import Iterable
from types import ModuleType

__all__ = ["forget_import_error_tracebacks"]


def _forget(err: BaseException) -> None:
    """Drop the traceback of ``err`` and of the errors it was raised from or while handling."""
    seen: set[int] = set()
    while err is not None and id(err) not in seen:
        seen.add(id(err))
        err.__traceback__ = None
        if err.__cause__ is not None:
            _forget(err.__cause__)
        err = err.__context__


def forget_import_error_tracebacks(modules: Iterable[ModuleType | None]) -> int:
    """Drop the tracebacks of the ImportErrors kept by ``modules`` (module docstring); return how many had one."""
    forgotten = 0
    for module in modules:
        if not isinstance(module, ModuleType):
            continue  # sys.modules may hold None (a blocked import) or a stand-in object
        for value in list(vars(module).values()):
            kept = [value]
            if type(value).__module__ == module.__name__ and isinstance(getattr(value, "__dict__", None), dict):
                kept += list(vars(value).values())  # shimmy's NotInstallClass(install_message, import_exception)
            for err in kept:
                if isinstance(err, ImportError) and err.__traceback__ is not None:
                    _forget(err)
                    forgotten += 1
    return forgotten
