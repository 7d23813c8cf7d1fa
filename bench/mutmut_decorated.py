"""mutmut, taught to mutate FastAPI routes and properties: `python bench/mutmut_decorated.py run ...`.

mutmut 3 leaves every decorated function alone (its reasons: copying a function for the
trampoline would run `@app.post("/x")` once per copy; a decorator's arguments run at import;
`@property` broke its signature copy). For the decorators below none of that holds once the
copies are bare:

- route decorators (`@router.get(...)`, `.post`, `.put`, `.delete`, `.patch`, `.websocket`, ...,
  on any object) register the function they are handed and return it unchanged;
- `@property` (a getter; setters and deleters stay skipped: they share their getter's name).

For such a function the trampoline keeps the decorators (so the route registers the trampoline,
which mutmut's `wraps` makes look like the original to FastAPI's signature inspection), and the
original's copy and the mutants are emitted without them (plain functions the trampoline calls,
never registered). The decorators' own arguments are still never mutated. Routes nested in a
factory function (`make_xr_router`) were already mutated with their factory's body, if that
body is reached, once the nested function is no longer skipped.

This patches mutmut in the process that generates the mutants (its worker pool forks from it),
so no file of the tree changes shape and mutmut is used as released (pinned <4 in pyproject).
"""

from __future__ import annotations

import libcst as cst
from mutmut.mutation import file_mutation

ROUTE_METHODS = frozenset({"get", "post", "put", "patch", "delete", "head", "options", "trace", "websocket",
                           "api_route", "api_websocket_route"})


def _is_route_decorator(decorator: cst.BaseExpression) -> bool:
    return (isinstance(decorator, cst.Call) and isinstance(decorator.func, cst.Attribute)
            and decorator.func.attr.value in ROUTE_METHODS)


def bare_copies_allowed(function: cst.FunctionDef) -> bool:
    """Every decorator of `function` registers or wraps it without side effects a bare copy would repeat."""
    decorators = [d.decorator for d in function.decorators]
    if not decorators:
        return False
    if all(_is_route_decorator(d) for d in decorators):
        return True
    return len(decorators) == 1 and isinstance(decorators[0], cst.Name) and decorators[0].value == "property"


_original_skip = file_mutation.MutationVisitor._skip_node_and_children
_original_arrangement = file_mutation.function_trampoline_arrangement


def _skip_node_and_children(self, node: cst.CSTNode) -> bool:
    if not (isinstance(node, cst.FunctionDef) and bare_copies_allowed(node)):
        return _original_skip(self, node)
    # Judge the function as if undecorated (pragmas, never-mutate names, ...), keeping the node
    # itself: the visitor's position metadata is keyed by node identity.
    decorators = node.decorators
    object.__setattr__(node, "decorators", ())
    try:
        return _original_skip(self, node)
    finally:
        object.__setattr__(node, "decorators", decorators)


def _function_trampoline_arrangement(function: cst.FunctionDef, mutants, class_name):
    declarations, nodes, assignments, names = _original_arrangement(function, mutants, class_name)
    if bare_copies_allowed(function):
        # nodes[0] is the trampoline (the function's decorators, then mutmut's); the rest are the
        # original's copy and the mutants: bare.
        nodes = [nodes[0], *(n.with_changes(decorators=[]) for n in nodes[1:])]
    return declarations, nodes, assignments, names


def install() -> None:
    file_mutation.MutationVisitor._skip_node_and_children = _skip_node_and_children
    file_mutation.function_trampoline_arrangement = _function_trampoline_arrangement


if __name__ == "__main__":
    install()
    from mutmut.__main__ import cli

    cli()
