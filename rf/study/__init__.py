"""User studies as a feature: a study definition, counterbalanced assignment, results and analysis."""
