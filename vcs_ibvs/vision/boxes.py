"""Axis-aligned pixel boxes (x0, y0, x1, y1), x1 and y1 exclusive: overlaps merged."""


def merge_overlapping(boxes):
    """
    Return the boxes with every overlapping pair replaced by its bounding box, as tuples.

    Empty boxes are dropped; a merged box that now overlaps one merged before is merged
    again, so the boxes returned do not overlap.
    """
    merged = []
    for box in boxes:
        box = [int(v) for v in box]
        if box[2] <= box[0] or box[3] <= box[1]:
            continue
        again = True
        while again:
            again = False
            for other in merged:
                if (box[0] < other[2] and other[0] < box[2] and box[1] < other[3]
                        and other[1] < box[3]):
                    merged.remove(other)
                    box = [min(box[0], other[0]), min(box[1], other[1]),
                           max(box[2], other[2]), max(box[3], other[3])]
                    again = True
                    break
        merged.append(box)
    return [tuple(b) for b in merged]
