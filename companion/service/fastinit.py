"""A faster ``__init__`` for the frozen dataclasses made on every control step (no equation of
the paper).

A frozen dataclass's generated ``__init__`` sets each field through ``object.__setattr__`` (a
call per field); :func:`fast_frozen` replaces it by one that stores the same fields, with the
same defaults and in the same order, straight into the instance's ``__dict__``. The class stays
a frozen dataclass (assignment still raises ``FrozenInstanceError``; ``==``, ``repr``, ``hash``
and ``fields`` are unchanged). A class it cannot do (a ``default_factory``, ``__post_init__``,
``__slots__``, an ``InitVar`` or a field left out of ``__init__``) is returned unchanged, so a
field added later keeps working.
"""
from __future__ import annotations

import dataclasses


def fast_frozen(cls):
    fields = dataclasses.fields(cls)
    if (hasattr(cls, "__post_init__") or "__slots__" in cls.__dict__
            or len(fields) != len(cls.__dataclass_fields__)     # an InitVar or a ClassVar
            or any(not f.init or f.default_factory is not dataclasses.MISSING for f in fields)):
        return cls
    defaults = {f"_d_{f.name}": f.default for f in fields if f.default is not dataclasses.MISSING}
    params = ", ".join(f.name + (f"=_d_{f.name}" if f"_d_{f.name}" in defaults else "")
                       for f in fields)
    body = "".join(f"    d[{f.name!r}] = {f.name}\n" for f in fields) or "    pass\n"
    src = f"def __init__(self, {params}):\n    d = self.__dict__\n{body}"
    namespace: dict = {}
    exec(src, dict(defaults), namespace)          # the same way dataclasses makes its __init__
    init = namespace["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    cls.__init__ = init
    return cls
