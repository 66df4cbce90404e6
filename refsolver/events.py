"""The run's event recorder: sink creations and accretions, one `EventLog`
per output interval.

One recorder serves both sides: `refsolver.sinks.SinkModule` reports events
by calling it (``recorder(kind, **fields)``, the ``record`` callback), and a
run driver or a user logs them directly with `EventRecorder.accretion` and
`EventRecorder.creation`.  `refsolver.simulation.run` calls `flush` at every
output time and stores the log in that snapshot, so each file holds the
events of (previous output, its time].  Columns:
`clustertrace.core.snapshot.ACCRETION_COLUMNS`, ``CREATION_COLUMNS``,
``MEMBER_COLUMNS``; units pc, Msun, Myr.
"""
from __future__ import annotations

import numpy as np
import pandas as pd

from clustertrace.core.snapshot import (ACCRETION_COLUMNS, CREATION_COLUMNS,
                                        MEMBER_COLUMNS, EventLog)

__all__ = ["EventRecorder", "dispatch_record"]

_INTS = {"gas_id": "int64", "sink_id": "int64"}
_CREATION_INTS = {"sink_id": "int64", "protosink_id": "int64", "n_members": "int64"}


class EventRecorder:
    """Collects sink events; `flush` returns them as an `EventLog`.

    Parameters
    ----------
    t_start : float
        Start of the first interval [Myr]; ``-inf`` for a run's first log.
    """

    def __init__(self, t_start=-np.inf):
        self.t_start = float(t_start)
        self._acc: list[pd.DataFrame] = []
        self._cre: list[dict] = []
        self._mem: list[pd.DataFrame] = []

    # -- the SinkModule's record callback --------------------------------------
    def __call__(self, kind, **fields):
        """Store one record of `refsolver.sinks.SinkModule` (see `dispatch_record`)."""
        dispatch_record(self, kind, **fields)

    # -- direct logging -----------------------------------------------------
    def accretion(self, time, gas_id, sink_id, pos, vel, mass):
        """Log accreted gas particles.

        Parameters
        ----------
        time : float
            Accretion time [Myr].
        gas_id : (K,) array_like of int
            Accreted gas ids.
        sink_id : (K,) array_like of int or int
            The accreting sink of each.
        pos, vel : (K, 3) array_like
            Gas position [pc] and velocity [pc/Myr] just before accretion.
        mass : (K,) array_like
            Gas masses [Msun].
        """
        gid = np.asarray(gas_id, dtype=np.int64).reshape(-1)
        k = len(gid)
        pos = np.asarray(pos, float).reshape(k, 3)
        vel = np.asarray(vel, float).reshape(k, 3)
        self._acc.append(pd.DataFrame({
            "gas_id": gid, "sink_id": np.broadcast_to(np.asarray(sink_id, np.int64), (k,)),
            "time": np.full(k, float(time)), "x": pos[:, 0], "y": pos[:, 1],
            "z": pos[:, 2], "vx": vel[:, 0], "vy": vel[:, 1], "vz": vel[:, 2],
            "mass": np.broadcast_to(np.asarray(mass, float), (k,))})[ACCRETION_COLUMNS])

    def creation(self, time, sink_id, protosink_id, member_ids):
        """Log a new sink.

        Parameters
        ----------
        time : float
            Creation time [Myr].
        sink_id : int
            The new sink's id.
        protosink_id : int
            Gas id of the particle the sink formed on; must be in ``member_ids``.
        member_ids : array_like of int
            Gas ids of every particle that went into the sink.
        """
        members = np.asarray(member_ids, dtype=np.int64).reshape(-1)
        if int(protosink_id) not in set(members.tolist()):
            raise ValueError(f"EventRecorder.creation: protosink {protosink_id} is not "
                             f"among the members of sink {sink_id}")
        self._cre.append({"sink_id": int(sink_id), "protosink_id": int(protosink_id),
                          "time": float(time), "n_members": len(members)})
        self._mem.append(pd.DataFrame({"sink_id": np.full(len(members), int(sink_id)),
                                       "gas_id": members}))

    # -- logs ---------------------------------------------------------------
    @property
    def n_pending(self) -> int:
        """Number of events (accreted particles + new sinks) not yet flushed."""
        return sum(len(a) for a in self._acc) + len(self._cre)

    def event_log(self, t_start=None, t_end=np.inf) -> EventLog:
        """What was recorded, as an `EventLog` covering (t_start, t_end] [Myr]
        (default start: the recorder's); the records are kept."""
        acc = (pd.concat(self._acc, ignore_index=True) if self._acc
               else EventLog().accretion)
        cre = (pd.DataFrame(self._cre, columns=CREATION_COLUMNS) if self._cre
               else EventLog().creation)
        mem = (pd.concat(self._mem, ignore_index=True)[MEMBER_COLUMNS] if self._mem
               else EventLog().creation_members)
        return EventLog(accretion=acc.astype(_INTS), creation=cre.astype(_CREATION_INTS),
                        creation_members=mem.astype("int64"),
                        t_start=self.t_start if t_start is None else float(t_start),
                        t_end=float(t_end))

    def reset(self, t_start):
        """Drop pending events and start a new interval at ``t_start`` [Myr]."""
        self.__init__(t_start)

    def clear(self):
        """Drop pending events; the interval's start stays."""
        self.reset(self.t_start)

    def flush(self, t_end) -> EventLog:
        """The log of (t_start, t_end]; the next interval starts at ``t_end``."""
        log = self.event_log(self.t_start, t_end)
        self.reset(t_end)
        return log


def dispatch_record(recorder, kind, **fields):
    """Hand one `refsolver.sinks.SinkModule` record to ``recorder``'s methods.

    ``recorder`` is anything with ``accretion(time, gas_id, sink_id, pos, vel,
    mass)`` and ``creation(time, sink_id, protosink_id, member_ids)`` (an
    `EventRecorder`, or a user's own).  ``kind="accretion"``: arrays named as
    ``ACCRETION_COLUMNS`` (``time`` per particle; one call per distinct
    time); ``kind="creation"``: ``time``, ``sink_id``, ``protosink_id``,
    ``member_ids`` (other fields, e.g. the sink's ``mass``, are not passed).
    """
    if kind == "accretion":
        missing = set(ACCRETION_COLUMNS) - set(fields)
        if missing:
            raise ValueError(f"accretion record without {sorted(missing)}")
        t = np.asarray(fields["time"], dtype=float).reshape(-1)
        for tt in np.unique(t):        # one call per time (one in practice)
            sel = t == tt
            recorder.accretion(
                float(tt), np.asarray(fields["gas_id"])[sel],
                np.broadcast_to(np.asarray(fields["sink_id"]), t.shape)[sel],
                np.column_stack([np.asarray(fields[c])[sel] for c in ("x", "y", "z")]),
                np.column_stack([np.asarray(fields[c])[sel] for c in ("vx", "vy", "vz")]),
                np.broadcast_to(np.asarray(fields["mass"], float), t.shape)[sel])
    elif kind == "creation":
        missing = {"time", "sink_id", "protosink_id", "member_ids"} - set(fields)
        if missing:
            raise ValueError(f"creation record without {sorted(missing)}")
        recorder.creation(fields["time"], fields["sink_id"], fields["protosink_id"],
                          fields["member_ids"])
    else:
        raise ValueError(f"unknown record kind {kind!r}; expected 'accretion' or "
                         "'creation'")
