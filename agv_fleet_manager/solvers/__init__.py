"""Solver backends behind one interface (DESIGN.md §3)."""

from .base import (
    Availability,
    Backend,
    BackendError,
    BackendLicenceError,
    BackendUnavailable,
    ProblemTooLargeError,
    QuboBackend,
    SolveResult,
    decode_samples,
    greedy_repair,
)
from .registry import availability, backend_names, describe, get_backend, register

__all__ = [
    "Availability", "Backend", "BackendError", "BackendLicenceError", "BackendUnavailable",
    "ProblemTooLargeError", "QuboBackend", "SolveResult", "availability", "backend_names",
    "decode_samples", "describe", "get_backend", "greedy_repair", "register",
]
