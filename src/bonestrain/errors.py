"""Error types. Every error raised for bad input says which file, which field and
what was expected, in one line, so that the CLI can print it as is."""


class BonestrainError(Exception):
    """Base class of every error bonestrain raises for bad input or bad state."""


class DataFileError(BonestrainError):
    """A registry data file is missing, unreadable or has the wrong hash."""


class InputError(BonestrainError):
    """An input file or value is malformed (wrong units, NaNs, missing columns...)."""


class GeometryError(BonestrainError):
    """A surface or mesh is unusable (not watertight, inverted elements...)."""


class ModelError(BonestrainError):
    """The musculoskeletal model lacks a body, joint or muscle that was asked for."""


class SingularModelError(BonestrainError):
    """The FE model is not constrained against some rigid-body modes."""
