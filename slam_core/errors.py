"""One exception root for the project; the CLI turns it into a one-line message and exit code 2."""


class BlendslamError(Exception):
    """Root of every error blendslam raises on purpose (bad input, bad files, bad arguments)."""


class DatasetError(BlendslamError):
    """A sequence on disk is missing files, has unreadable frames or inconsistent metadata."""


class FormatError(BlendslamError):
    """A file is not in the format it claims to be (truncated PLY, corrupt EXR, bad TUM line)."""


def error_line(e: BaseException, out=None) -> tuple[int, str]:
    """(exit code, one line) for an exception reaching the command line: 2 for bad input and for what
    the system refused (no space, no permission: OSError; named by the file, else by ``out``), 1 for a
    bug (with a pointer to the traceback)."""
    from slam_core.io.outdir import os_error_line

    if isinstance(e, BlendslamError):
        code, msg = 2, str(e)
    elif isinstance(e, OSError):
        code, msg = 2, os_error_line(out or "", e)
    elif isinstance(e, MemoryError):
        code, msg = 2, "out of memory"
    else:
        code, msg = 1, f"internal error: {type(e).__name__}: {e} (BLENDSLAM_DEBUG=1 shows the traceback)"
    return code, " ".join(msg.split()) or type(e).__name__
