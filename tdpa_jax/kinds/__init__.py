"""Study kinds as plug-ins: one module per kind (its spec, runner and sweep support), one registry.

``kinds.resolve_study("ch3-6dof-hug")`` loads a built-in or TOML study of any kind; ``kinds.get_kind``
and ``kinds.kind_of`` give the ``StudyKind`` that the engines work through (``kinds.base``).
"""
from .base import ChunkProgram, StudyKind, SweepReport, SweepSupport
from .registry import (BUILTIN_DIR, DEFAULT_KIND, KINDS, builtin_studies, get_kind, kind_of, load_study,
                       parse_any_study, resolve_study, run_study, with_duration)

__all__ = ["BUILTIN_DIR", "DEFAULT_KIND", "KINDS", "ChunkProgram", "StudyKind", "SweepReport", "SweepSupport",
           "builtin_studies", "get_kind", "kind_of", "load_study", "parse_any_study", "resolve_study", "run_study",
           "with_duration"]
