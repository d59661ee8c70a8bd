"""The scenario language: loading, validating and resolving campaign files."""

from railcert.harness.scenario.loader import (
    DEFAULT_MAX_CASES, Axis, Constraint, ExpandMode, Matcher, ResolvedTemplates, ScenarioSpec, load_scenario,
)

__all__ = ["DEFAULT_MAX_CASES", "Axis", "Constraint", "ExpandMode", "Matcher", "ResolvedTemplates", "ScenarioSpec",
           "load_scenario"]
