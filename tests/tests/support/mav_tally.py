"""What the pymavlink scripts count on every stream they decode."""


class Tally:
    """Messages by type, their senders, the gaps in each sender's sequence numbers and the
    frames pymavlink could not decode (BAD_DATA)."""

    def __init__(self):
        self.counts = {}
        self.senders = set()
        self.last_seq = {}
        self.gaps = 0
        self.bad = 0

    def add(self, msg):
        """Counts `msg`; returns its type, or None for BAD_DATA."""
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.bad += 1
            return None
        self.counts[kind] = self.counts.get(kind, 0) + 1
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        self.senders.add(src)
        seq = msg.get_seq()
        if src in self.last_seq:
            self.gaps += (seq - self.last_seq[src] - 1) % 256
        self.last_seq[src] = seq
        return kind

    def summary(self, mav):
        """The tally as the JSON summary's fields, with `mav`'s receive errors."""
        return {
            "counts": self.counts,
            "senders": sorted([list(s) for s in self.senders]),
            "sequence_gaps": self.gaps,
            "bad_data": self.bad,
            "receive_errors": getattr(mav, "total_receive_errors", 0),
        }
