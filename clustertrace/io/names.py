"""Damaged names: what every reader checks of the dataset and tag names it
maps to our columns (issue 17).

A damaged name must not make a column disappear: a reader that does not find
``Density`` would otherwise read a file without ``rho`` (and expose the
damaged dataset as ``raw_Dansity``).  Three kinds of damage are recognised:

* a name that is not printable text (control characters, bytes that are not
  UTF-8): no code writes such names;
* a name that is one flipped bit away from a name the reader knows and that
  is absent (``Dansity`` for ``Density``, ``sp)nx`` for ``spinx``).  Of the
  names of one group, two that differ in one bit are always one damaged
  copy of the other: no code writes both of a known name and such a
  neighbour;
* a known, absent name followed by a blank and more characters
  (``maccreted     (``: a flipped bit in a Fortran tag's blank padding);
  no code writes names with blanks inside.

Unknown names that are neither (a new array of a newer code version) are
read as ``raw_<name>``, as before.
"""
from __future__ import annotations

from ..core.errors import SnapshotError

__all__ = ["one_bit_apart", "check_names", "damaged_name"]


def one_bit_apart(a: str, b: str) -> bool:
    """True when ``a`` and ``b`` (as UTF-8 bytes) differ in exactly one bit."""
    x = a.encode("utf-8", "surrogateescape")
    y = b.encode("utf-8", "surrogateescape")
    if len(x) != len(y):
        return False
    diff = [p ^ q for p, q in zip(x, y) if p != q]
    return len(diff) == 1 and diff[0] & (diff[0] - 1) == 0


def damaged_name(name, names, known):
    """Why ``name`` (one of ``names``) looks damaged, or None.

    Parameters
    ----------
    name : str
        A member name as h5py decodes it (utf-8, surrogateescape) or a tag.
    names : collection of str
        Every name of the same group (to tell which known names are absent).
    known : collection of str
        The names the reader maps to columns.

    Returns
    -------
    str or None
        The reason, for an error message.
    """
    if not name or not name.isprintable():
        return f"a name of printable characters; found {name!r} (a damaged name?)"
    if name in known:
        return None
    for k in known:
        if k in names:
            continue
        if one_bit_apart(name, k):
            return (f"{k!r}; found {name!r}, one bit away from it, and no {k!r} "
                    "(a damaged name?)")
        if name.startswith(k) and name[len(k)].isspace():
            return (f"{k!r}; found {name!r}, {k!r} with damaged padding after it, and "
                    f"no {k!r} (a damaged name?)")
    return None


def check_names(path, where, names, known):
    """Raise `SnapshotError` for the first damaged name of ``names``.

    Parameters
    ----------
    path : str
        The file (for the message).
    where : str
        The group or record the names belong to (``"/PartType0"``,
        ``"gas (block 1) array tags"``).
    names : sequence of str
        Its member names, in file order.
    known : collection of str
        The names the reader maps to columns.
    """
    present = set(names)
    for name in names:
        why = damaged_name(name, present, known)
        if why is not None:
            raise SnapshotError(path, f"{where}/{name!r}" if where.startswith("/")
                                else f"{where}: {name!r}", why)
