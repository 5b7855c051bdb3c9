"""``snocp analyze``: do the learned A, B approximate the plant's Jacobians df/dx, df/du?

One job per module, imports pointing one way (each module imports only those listed before it):
``batch`` (CasADi evaluated at S points), ``truth`` (the plant's Jacobians, finite differences of
its simulator, the secant), ``metrics`` (errors and statistics), ``comparison`` (the model against
the truth at a set of states), ``sets`` (the random, data and closed-loop states), ``verdict``,
``tables`` (the printed result), ``plots`` (matplotlib, imported when drawing) and ``analyze``
(the orchestrator, whose docstring explains the analysis). This file imports none of them.
"""
