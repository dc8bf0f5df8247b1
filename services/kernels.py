"""The compiled (numba) kernels of this process: which exist, which type signatures each has
compiled or loaded from the cache, and a watch on compilations.

numba compiles a kernel at its first call, once per argument type signature (`cache=True`
keeps the machine code on disk: a later process loads it instead, in milliseconds). A kernel
first met on a service's hot path stalls that path for seconds (a cold cache) or milliseconds
(a warm one), so every service runs its warm-up (`ServiceBase.warm_up`) before it says ready;
`signatures()` before and after shows what the warm-up brought in, and a signature that
appears after ready is a kernel the warm-up missed (`ServiceBase` logs it by name and counts
it in its health, `late_kernels`).
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from numba.core import event
from numba.core.dispatcher import Dispatcher

PACKAGES = ("dynamics", "estimator", "planner", "sim", "firmware_bridge", "services",
            "analysis", "cli")

Signatures = dict[str, frozenset[str]]


def _name(d: Dispatcher) -> str:
    f = d.py_func
    return f"{f.__module__}.{f.__qualname__}"


def dispatchers() -> dict[str, Dispatcher]:
    """Every numba kernel defined at module level in the project's loaded modules, by name."""
    out: dict[str, Dispatcher] = {}
    for mod_name, mod in list(sys.modules.items()):
        if mod is None or mod_name.split(".")[0] not in PACKAGES:
            continue
        for attr, v in list(vars(mod).items()):
            if isinstance(v, Dispatcher):
                out.setdefault(f"{mod_name}.{attr}", v)
    return out


def signatures() -> Signatures:
    """Kernel name -> the argument type signatures it has compiled or loaded so far."""
    return {name: frozenset(str(sig) for sig in list(d.overloads))
            for name, d in dispatchers().items()}


def new_signatures(before: Signatures, after: Signatures) -> list[str]:
    """`kernel(signature)` for every signature in `after` that `before` lacks."""
    return sorted(f"{name}{sig}" for name, sigs in after.items()
                  for sig in sigs - before.get(name, frozenset()))


@dataclass
class Compile:
    """One compilation: the kernel, its argument types and how long it took (s)."""

    kernel: str
    args: str
    seconds: float


@dataclass
class CompileWatch(event.Listener):
    """Records numba's "numba:compile" events (numba.core.event) while registered.
    `compiles`: the outermost compilations (a kernel compiles the kernels it calls inside its
    own event, numba's own helpers included); `signatures`: every project kernel signature
    compiled, at any depth. `on_compile(c)`, when given, is called for each outermost one, in
    the compiling thread."""

    on_compile: Callable[[Compile], None] | None = None
    compiles: list[Compile] = field(default_factory=list)
    signatures: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        self._local = threading.local()

    def on_start(self, ev: event.Event) -> None:
        stack = getattr(self._local, "stack", None)
        if stack is None:
            stack = self._local.stack = []
        stack.append(time.perf_counter())

    def on_end(self, ev: event.Event) -> None:
        stack = self._local.stack
        t0 = stack.pop()
        d = ev.data.get("dispatcher")
        name = _name(d) if d is not None else "?"
        args = ev.data.get("args")
        if name.split(".")[0] in PACKAGES:
            self.signatures.append(f"{name}{tuple(args) if args is not None else ''}")
        if stack:
            return
        c = Compile(name, str(args), time.perf_counter() - t0)
        self.compiles.append(c)
        if self.on_compile is not None:
            self.on_compile(c)

    def __enter__(self) -> CompileWatch:
        event.register("numba:compile", self)
        return self

    def __exit__(self, *_: object) -> None:
        event.unregister("numba:compile", self)


@dataclass
class WarmUp:
    """What a warm-up brought in: new kernel signatures (compiled here or loaded from the
    cache), the compilations among them, and the wall time."""

    seconds: float
    signatures: list[str]
    compiles: list[Compile]
    compiled_signatures: int = 0
    detail: dict = field(default_factory=dict)

    @property
    def compiled(self) -> int:
        """New signatures compiled here (the rest were loaded from the cache)."""
        return min(self.compiled_signatures, len(self.signatures))

    @property
    def loaded(self) -> int:
        return len(self.signatures) - self.compiled

    def summary(self) -> str:
        return (f"{len(self.signatures)} kernel signatures ready in {self.seconds:.1f} s "
                f"({self.compiled} compiled, {self.loaded} from the cache)")


def timed_warm_up(fn, *args, **kwargs) -> WarmUp:
    """Run `fn(*args, **kwargs)` and say which kernels it compiled or loaded, and how long it
    took; fn's return value (a dict, if any) becomes `detail`."""
    before = signatures()
    t0 = time.perf_counter()
    with CompileWatch() as watch:
        detail = fn(*args, **kwargs)
    seconds = time.perf_counter() - t0
    return WarmUp(seconds, new_signatures(before, signatures()), list(watch.compiles),
                  len(set(watch.signatures)), detail if isinstance(detail, dict) else {})
