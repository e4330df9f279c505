"""Test helper: the jitted calls inside a traced program (``jax.make_jaxpr``)."""

import jax.extend.core


def _subjaxprs(params):
  for value in params.values():
    for v in value if isinstance(value, (tuple, list)) else (value,):
      if isinstance(v, jax.extend.core.ClosedJaxpr):
        yield v.jaxpr
      elif isinstance(v, jax.extend.core.Jaxpr):
        yield v


def jit_call_input_shapes(jaxpr, name: str) -> list[tuple[tuple[int, ...], ...]]:
  """Input shapes of every call of the jitted function called ``name`` in ``jaxpr`` (a
  ClosedJaxpr or Jaxpr), nested calls included, in program order."""
  jaxpr = getattr(jaxpr, "jaxpr", jaxpr)
  found = []
  for eqn in jaxpr.eqns:
    if eqn.primitive.name in ("pjit", "jit") and eqn.params.get("name") == name:
      found.append(tuple(tuple(v.aval.shape) for v in eqn.invars))
    for sub in _subjaxprs(eqn.params):
      found += jit_call_input_shapes(sub, name)
  return found
