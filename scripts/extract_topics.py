"""Copy the topics matching a regex from one rosbag2 bag into a new one (schemas, QoS kept).

Usage: .venv/bin/python scripts/extract_topics.py SRC_BAG DST_BAG REGEX [--every N]
    [--stamp-time]
--every N keeps every N-th message of each 1 kHz stream (bags small enough for the repo).
--stamp-time sets each log time to the message's own stamp (plus the bag's start time):
a lockstep run is recorded at wall receive times, slower than real time, and a replayed
leader must keep the sim timing. Every kept topic must start with a stamp (a Header or a
builtin_interfaces/Time: the first 8 bytes after the 4-byte CDR encapsulation).
"""

from __future__ import annotations

import argparse
import re
import struct

from cell.bag import BagReader, BagWriter, qos_profiles_to_yaml


def main() -> None:
    """Copy."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('src')
    ap.add_argument('dst')
    ap.add_argument('regex')
    ap.add_argument('--every', type=int, default=1)
    ap.add_argument('--stamp-time', action='store_true')
    args = ap.parse_args()
    pat = re.compile(args.regex)
    reader = BagReader(args.src)
    keep = {name: info for name, info in reader.topics.items() if pat.search(name)}
    counts = dict.fromkeys(keep, 0)
    with BagWriter(args.dst) as writer:
        for name, info in keep.items():
            writer.add_topic(name, info.type_name,
                             qos_yaml=qos_profiles_to_yaml(info.offered_qos))
        for m in reader.messages(topics=set(keep)):
            counts[m.topic] += 1
            if (counts[m.topic] - 1) % args.every == 0:
                t = m.log_time_ns
                if args.stamp_time:
                    little = m.data[1] == 1           # CDR_LE encapsulation id 0x0001
                    sec, nsec = struct.unpack('<iI' if little else '>iI', m.data[4:12])
                    t = reader.start_time_ns + sec * 1_000_000_000 + nsec
                writer.write(m.topic, m.data, t)
    print(f'{args.dst}: {sum(1 for _ in BagReader(args.dst).messages())} messages on '
          f'{len(keep)} topics')


if __name__ == '__main__':
    main()
