"""The receive side of one stream, shared by the master and slave shells: restarts, clock, delays."""
from __future__ import annotations

from netem.link.stats import DelayTracker, duration_stats

#: unsynced samples after which the receiver says why it drops them
UNSYNCED_WARN_AFTER = 50
#: a one-way delay beyond this (either sign) means the stamps are on another clock
IMPLAUSIBLE_DELAY_S = 1.0


class Resync:
    """Peer restarts seen by one side: for each new peer session, the time from its first
    datagram reaching the link to its first stream sample fed to the predictors
    (``resync_s``), and the outage from the old session's last sample (``gap_s``,
    which includes the peer's own start-up time)."""

    def __init__(self):
        self.session = None
        self.last_arrival = None
        self.events: list[dict] = []

    def sample(self, link, msg, now: float) -> bool:
        """Call for each accepted stream sample; True when it starts a new peer session."""
        new = self.session is not None and msg.session != self.session
        if new:
            first = link.pair_first_seen_ns if link.pair_first_seen_ns is not None else msg.recv_time_ns
            self.events.append({"from": f"{self.session:016x}", "to": f"{msg.session:016x}",
                                "resync_s": now - first / 1e9,
                                "pair_wait_s": (link.paired_at_ns - first) / 1e9 if link.paired_at_ns else None,
                                "gap_s": None if self.last_arrival is None else now - self.last_arrival})
        self.session = msg.session
        self.last_arrival = now
        return new

    def summary(self) -> dict:
        return {"restarts": len(self.events), "resync_s": duration_stats([e["resync_s"] for e in self.events]),
                "events": self.events[:20]}


def link_summary(link, bank, received: int) -> dict:
    """The summary's receive-side sample counters (the remote stream this side predicts).

    ``received`` counts the stream's samples (the link's ``accepted`` also counts HELLO/BYE).
    """
    return {"received": received, "lost": link.lost, "late": bank.ignored,
            "out_of_order": link.out_of_order}


class SampleClock:
    """Remote sample times on the local clock, kept increasing within a peer session.

    The link's applied offset slews by up to 5 % of the elapsed time; when two
    samples were taken close together (a late tick followed by an on-time one)
    and the receiver was briefly stalled, that slew could otherwise order them
    backwards on our clock and a predictor would drop the newer one as late.
    """

    def __init__(self):
        self.session = None
        self.last_remote = None
        self.last_local = None

    def local(self, link, msg) -> float:
        t = link.to_local_ns(msg.sample_time_ns)
        if msg.session != self.session:
            self.session, self.last_remote, self.last_local = msg.session, None, None
        if self.last_remote is not None and msg.sample_time_ns > self.last_remote and t <= self.last_local:
            t = self.last_local + 1            # 1 ns later: order kept, time bent by < the slew
        if self.last_remote is None or msg.sample_time_ns > self.last_remote:
            self.last_remote, self.last_local = msg.sample_time_ns, t
        return t / 1e9


class RemoteStream:
    """The receive side both process shells share, for the one stream each predicts.

    Per tick, ``poll`` drains the link and returns the stream's samples as
    ``(sample time on our clock, message)``: it filters the stream's kind,
    notices a restarted peer (``on_restart`` resets the predictors), drops and
    counts samples that arrive before the link has a clock-offset estimate
    (their time stamps cannot be put on our clock yet), keeps converted sample
    times increasing, tracks the delays, and publishes the received values.
    ``summary`` adds the receive-side figures to the process summary. Messages
    of the kinds in ``others`` go to their handler as they come (no sample time).
    """

    def __init__(self, kind, name: str, log, on_restart, on_new_peer=None, peer: str = "peer",
                 others: dict | None = None):
        self.kind, self.name, self.log, self.peer = kind, name, log, peer
        self.others = dict(others or {})
        self.on_restart, self.on_new_peer = on_restart, on_new_peer
        self.delays = DelayTracker()
        self.clock = SampleClock()
        self.resync = Resync()
        self.received = 0
        self.unsynced = 0
        self._warned_at = float("-inf")

    def poll(self, link, now: float, tel) -> list:
        out = []
        for msg in link.receive():
            if msg.kind != self.kind:
                if msg.kind in self.others:
                    self.others[msg.kind](msg)
                continue
            self.received += 1
            old = self.resync.session
            if self.resync.sample(link, msg, now):
                self.log.info("%s session changed (%x -> %x): predictors reset; resync %.1f ms",
                              self.peer, old, msg.session, self.resync.events[-1]["resync_s"] * 1e3)
                self.on_restart()
            if old != msg.session and self.on_new_peer is not None:
                self.on_new_peer()
            if not link.synced:
                self.unsynced += 1
                if self.unsynced == UNSYNCED_WARN_AFTER:
                    self.log.warning("%d %s samples dropped as unsynced: no clock-offset estimate yet, "
                                     "because the peer's datagrams carry no echo (HAS_ECHO; docs/link.md, "
                                     "minimal client) or ours do not reach it", self.unsynced, self.name)
                continue
            t_s = self.clock.local(link, msg)
            delay = now - t_s
            self.delays.add(delay)
            if abs(delay) > IMPLAUSIBLE_DELAY_S and now - self._warned_at > 5.0:
                self._warned_at = now
                self.log.warning("%s sample %d is %.0f ms old (offset estimate %.1f ms, rtt %.1f ms, clock sync %s)%s",
                                 self.name, msg.seq, delay * 1e3, link.offset_ns / 1e6, link.rtt_ns / 1e6,
                                 link.clock_sync, "; with --clock-sync local both sides must stamp with one "
                                 "clock (CLOCK_MONOTONIC on one host)" if link.clock_sync == "local" else "")
            tel.put("link/delay_ms", now, delay * 1e3)
            tel.put(f"{self.name}/received", t_s, msg.values)
            if msg.truth is not None:
                tel.put(f"{self.name}/true", t_s, msg.truth)
            out.append((t_s, msg))
        return out

    def summary(self, link, bank, sent: int) -> dict:
        return {"samples": {"sent": sent, **link_summary(link, bank, self.received), "unsynced": self.unsynced},
                "link": {"rejected": dict(link.rejected), **link.stats()},
                "delay_ms": self.delays.summary(),
                "resync": self.resync.summary()}
