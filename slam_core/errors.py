"""One exception root for the project; the CLI turns it into a one-line message and exit code 2."""


class BlendslamError(Exception):
    """Root of every error blendslam raises on purpose (bad input, bad files, bad arguments)."""


class DatasetError(BlendslamError):
    """A sequence on disk is missing files, has unreadable frames or inconsistent metadata."""


class FormatError(BlendslamError):
    """A file is not in the format it claims to be (truncated PLY, corrupt EXR, bad TUM line)."""
