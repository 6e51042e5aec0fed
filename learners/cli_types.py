"""argparse ``type=`` checks shared by the ``ratff`` commands: each refuses a bad value with a one-line
message that names what is allowed (argparse adds the option's name)."""

from __future__ import annotations

import argparse

__all__ = ["folder", "jobs", "non_negative_float", "positive_int", "seed"]


def _integer(text: str, allowed, what: str) -> int:
    """``text`` as an int for which ``allowed(value)`` holds; ArgumentTypeError saying ``what`` is allowed."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None
    if not allowed(value):
        raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1.

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    int
        The value.

    Raises
    ------
    argparse.ArgumentTypeError
        If the text is not such an integer.
    """
    return _integer(text, lambda v: v >= 1, "a positive integer")


def jobs(text: str) -> int:
    """A number of parallel workers: an integer >= 1, or -1 for one per CPU.

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    int
        The number of workers (-1: one per CPU).

    Raises
    ------
    argparse.ArgumentTypeError
        If the text is not such an integer.
    """
    return _integer(text, lambda v: v >= 1 or v == -1, "a positive integer or -1 (one per CPU)")


def seed(text: str) -> int:
    """A random seed: an integer >= 0 (numpy and Gymnasium refuse negative seeds).

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    int
        The seed.

    Raises
    ------
    argparse.ArgumentTypeError
        If the text is not such an integer.
    """
    return _integer(text, lambda v: v >= 0, "an integer >= 0 (numpy seeds are non-negative)")


def folder(text: str) -> str:
    """A folder name that is not empty.

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    str
        The text, unchanged.

    Raises
    ------
    argparse.ArgumentTypeError
        If the text is empty or only white space.
    """
    if not text.strip():
        raise argparse.ArgumentTypeError("must name a folder, got an empty string")
    return text


def non_negative_float(text: str) -> float:
    """A number >= 0 (not NaN).

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    float
        The value.

    Raises
    ------
    argparse.ArgumentTypeError
        If the text is not a number, is negative or NaN.
    """
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a non-negative number, got {text!r}") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative number, got {text}")
    return value
