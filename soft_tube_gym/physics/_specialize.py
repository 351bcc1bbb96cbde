"""Compile a kernel chain for the material kinds a run uses, and only those.

Every strain-energy evaluation in the kernels branches on the material's kind, and the kernels
inline it (``inline="always"``) into every caller, so a chain compiled for all four kinds
carries Ogden's unrolled four terms into every RK4 stage and barrier row of every caller:
numba types and LLVM optimises that code at each site (about 500 s of compilation before the
first shielded batched step, measured on the 2-core CI machine), and the branch costs the
other kinds time at run time.

:func:`specialize` copies the numba functions of a kernel module into a chain for a set of
kinds: the same code objects (the arithmetic is written once), with the module's kind flags
(:data:`soft_tube_gym.physics.kernels.KIND_FLAGS`) set for those kinds only, so numba prunes the
other branches before typing them, and with every kernel the copies call rebound to its copy
in the same chain. Each copy has its own qualified name (``name__k0`` for Neo-Hookean, ``__k13``
for Mooney-Rivlin and Ogden together): numba's on-disk cache keys a function on its qualified
name and first line, so the chains' cached machine code never mixes. Chains are built lazily
(nothing compiles until a chain's function is first called) and memoised per module and kinds.
"""

from __future__ import annotations

import importlib
import types
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numba as nb
from numba.core.registry import CPUDispatcher

#: ``(module name, kinds) -> Chain``
_CHAINS: dict[tuple[str, frozenset[int]], Chain] = {}


@dataclass(frozen=True)
class Chain:
    """The numba functions of one kernel module, compiled for ``kinds`` only.

    Read a function as an attribute (``chain.hold_state``), under the module's own name for it;
    the chain of a module that calls another holds that module's kernels too.
    """

    module: str
    kinds: frozenset[int]
    functions: Mapping[str, CPUDispatcher] = field(repr=False)
    #: ``id(original dispatcher) -> its copy``, this chain's and its dependencies'
    remap: Mapping[int, CPUDispatcher] = field(repr=False)
    flags: Mapping[str, int] = field(repr=False, default_factory=dict)
    depends: tuple[str, ...] = field(repr=False, default=())

    def __getattr__(self, name: str) -> Any:
        try:
            return self.functions[name]
        except KeyError:
            raise AttributeError(f"{self.module} has no kernel {name!r}") from None

    def __reduce__(self) -> tuple[Any, ...]:
        # an environment holding a chain pickles (SubprocVecEnv, copy.deepcopy): the chain is
        # rebuilt by name in the other process, from its own cache
        return (_rebuild, (self.module, tuple(sorted(self.kinds)), dict(self.flags), self.depends))


def _rebuild(
    module: str, kinds: tuple[int, ...], flags: dict[str, int], depends: tuple[str, ...]
) -> Chain:
    return specialize(
        importlib.import_module(module), kinds, flags,
        [importlib.import_module(d) for d in depends],
    )  # fmt: skip


def specialize(
    module: types.ModuleType,
    kinds: Iterable[int],
    flags: Mapping[str, int],
    depends: Iterable[types.ModuleType] = (),
) -> Chain:
    """The chain of ``module``'s numba functions for the material ``kinds``.

    :param module: a module of numba kernels (functions made by ``numba.njit``).
    :param kinds: the material kind codes the chain must evaluate; any other kind gives NaN.
    :param flags: ``{global name: kind code}``: each flag that ``module`` defines is set to
        whether its kind is in ``kinds``.
    :param depends: kernel modules whose functions ``module`` calls (their chains for the same
        kinds are built first, and calls into them are rebound to their copies).
    """
    kinds = frozenset(int(k) for k in kinds)
    if not kinds:
        raise ValueError("a kernel chain needs at least one material kind")
    key = (module.__name__, kinds)
    if key in _CHAINS:
        return _CHAINS[key]
    remap: dict[int, CPUDispatcher] = {}
    functions: dict[str, CPUDispatcher] = {}  # the dependencies' kernels, then this module's
    for dep in depends:
        dep_chain = specialize(dep, kinds, flags, getattr(dep, "KERNEL_DEPENDS", ()))
        remap.update(dep_chain.remap)
        functions.update(dep_chain.functions)
    own = vars(module)
    namespace = dict(own)
    for name, code in flags.items():
        if name in namespace:
            namespace[name] = code in kinds
    suffix = "__k" + "".join(str(k) for k in sorted(kinds))
    for name, obj in own.items():
        if not isinstance(obj, CPUDispatcher) or obj.py_func.__globals__ is not own:
            continue  # not a kernel, or one imported from another module
        if id(obj) not in remap:  # an alias of one already copied reuses that copy
            f = obj.py_func
            copy = types.FunctionType(f.__code__, namespace, f.__name__ + suffix, f.__defaults__)
            copy.__qualname__ = f.__qualname__ + suffix
            copy.__doc__ = f.__doc__
            copy.__annotations__ = dict(f.__annotations__)
            options = {k: v for k, v in obj.targetoptions.items() if k != "nopython"}
            remap[id(obj)] = nb.njit(cache=True, **options)(copy)
        functions[name] = remap[id(obj)]
    for name, obj in list(namespace.items()):
        if isinstance(obj, CPUDispatcher) and id(obj) in remap:
            namespace[name] = remap[id(obj)]
    chain = Chain(
        module.__name__, kinds, types.MappingProxyType(functions), dict(remap), dict(flags),
        tuple(d.__name__ for d in depends),
    )  # fmt: skip
    _CHAINS[key] = chain
    return chain
