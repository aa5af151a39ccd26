"""CI and evaluation on top of the simulation core: scenarios, expectations, the executor, regression,
reports and weights validation. Imports ``harness.sim`` (and the planner, tuning), never the application."""
