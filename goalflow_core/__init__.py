"""goalflow_core: NAVSIM/OpenScene data, nuPlan maps, the procedural demo world and the GoalFlow model.

Importing this package does no work (no env reads, no map loading) and never imports rerun, viser or typer.
"""
