"""
The package's own share of a recorded run's latency: image published to first joint reference.

Read from a bag of the demos (``bag_record``'s publish times, the DDS source timestamps).
"""

import numpy as np
from vcs_ibvs import topics
from vcs_ibvs.io import ros

STAMP_MATCH_NS = 1000  # a reference's stamp is its image's through float seconds (~0.25 us)


def package_latencies_ms(reader):
    """
    Return ms from each image published to the first joint reference computed from it.

    The package's own share of the latency, the camera's excluded: the images' send time is
    the camera simulator's ground truth of the same stamp (published right after both
    images), the reference's its send time (the bag's publish times, DDS source
    timestamps); a servoing reference carries its image's stamp, to the controller's float
    seconds (within ``STAMP_MATCH_NS``). Empty when the recorder had no send times (every
    publish time its log time: a recorder spun by the EventsExecutor): receive times would
    put the recorder's own queue at both ends.
    """
    published, recorded = {}, False
    for _, msg_type, log, data, sent in reader.messages(
            [topics.ground_truth(r) for r in topics.ROLES], publish_time=True):
        stamp = ros.to_ns(reader.deserialize(msg_type, data).header.stamp)
        published[stamp] = max(sent, published.get(stamp, 0))
        recorded = recorded or sent != log
    if not recorded:
        return np.array([])
    stamps = np.array(sorted(published), dtype=np.int64)
    first = {}
    for _, msg_type, _, data, sent in reader.messages(topics.JOINT_REFERENCE, publish_time=True):
        msg = reader.deserialize(msg_type, data)
        if ros.reference_is_hold(msg):
            continue
        stamp = ros.to_ns(msg.header.stamp)
        k = int(np.searchsorted(stamps, stamp - STAMP_MATCH_NS))  # the first image stamp in
        if k < stamps.size and stamps[k] <= stamp + STAMP_MATCH_NS:  # the match window
            first.setdefault(int(stamps[k]), sent)
    return np.array([(first[s] - published[s]) * 1e-6 for s in sorted(first)])
