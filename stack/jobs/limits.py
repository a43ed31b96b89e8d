"""Acceptance limits of a plan that the CLI shows before any planner is imported."""

#: below this share of gauge points in tolerance the plan is flagged (--min-in-tolerance)
MIN_IN_TOLERANCE_PERCENT = 90.0
