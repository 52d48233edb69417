"""Counting loops in a jaxpr, for the tests that assert a program's structure (not collected
by pytest): through jit, custom rules, loops and conds."""

import jax


def _subjaxprs(eqn):
    def subs(v):
        if isinstance(v, jax.extend.core.ClosedJaxpr):
            yield v.jaxpr
        elif isinstance(v, jax.extend.core.Jaxpr):
            yield v
        elif isinstance(v, (tuple, list)):
            for x in v:
                yield from subs(x)

    for v in eqn.params.values():
        yield from subs(v)


def scan_depth(jaxpr) -> int:
    """The deepest nesting of `scan`s in a jaxpr."""
    return max((max((scan_depth(j) for j in _subjaxprs(eqn)), default=0)
                + (eqn.primitive.name == "scan") for eqn in jaxpr.eqns), default=0)


def scan_count(jaxpr) -> int:
    """How many `scan`s a jaxpr holds."""
    return sum((eqn.primitive.name == "scan") + sum(scan_count(j) for j in _subjaxprs(eqn))
               for eqn in jaxpr.eqns)
