"""Multi-objective IDA-PBC search: problem, inner matching solve, evaluation, refinement."""
