"""The exact CDR length of an rclpy message, and its serialization trimmed to it."""


#
# With rmw_fastrtps, rclpy.serialization.serialize_message returns the serializer's size
# *estimate*, so the buffer can end in a few uninitialised bytes (Empty: 8 bytes instead of 5).
# `ros2 bag record` stores the exact DDS payload, and strict readers (rosbags) reject the
# slack, so the writer trims the buffer to the length computed here (XCDR1, alignment counted
# from the end of the 4-byte encapsulation header).

_BASIC_SIZES = {'boolean': 1, 'octet': 1, 'char': 1, 'uint8': 1, 'int8': 1, 'uint16': 2,
                'int16': 2, 'uint32': 4, 'int32': 4, 'float': 4, 'uint64': 8, 'int64': 8,
                'double': 8}


class _UnknownLayout(Exception):
    """A field type whose CDR size is not computed here (wide strings, long double)."""


def _align(offset, size):
    return offset + (-offset) % size


def _struct_end(msg, offset):
    cls = type(msg)
    if not cls.SLOT_TYPES:  # empty message: rosidl adds one uint8 member
        return offset + 1
    for name, slot_type in zip(cls.get_fields_and_field_types(), cls.SLOT_TYPES):
        offset = _value_end(getattr(msg, name), slot_type, offset)
    return offset


def _value_end(value, slot_type, offset):
    kind = type(slot_type).__name__
    if kind == 'BasicType':
        size = _BASIC_SIZES.get(slot_type.typename)
        if size is None:
            raise _UnknownLayout(slot_type.typename)
        return _align(offset, size) + size
    if kind in ('UnboundedString', 'BoundedString'):
        return _align(offset, 4) + 4 + len(value.encode('utf-8')) + 1
    if kind == 'NamespacedType':
        return _struct_end(value, offset)
    if kind == 'Array':
        return _items_end(value, slot_type.value_type, offset)
    if kind in ('UnboundedSequence', 'BoundedSequence'):
        return _items_end(value, slot_type.value_type, _align(offset, 4) + 4)
    raise _UnknownLayout(kind)


def _items_end(values, value_type, offset):
    if type(value_type).__name__ == 'BasicType':
        size = _BASIC_SIZES.get(value_type.typename)
        if size is None:
            raise _UnknownLayout(value_type.typename)
        return _align(offset, size) + size * len(values) if len(values) else offset
    for value in values:
        offset = _value_end(value, value_type, offset)
    return offset


def cdr_length(msg):
    """Return the exact CDR length of an rclpy message (header included), or None if unknown."""
    try:
        return 4 + _struct_end(msg, 0)
    except (_UnknownLayout, AttributeError, TypeError, UnicodeError):
        return None


def serialize(msg):
    """Serialize an rclpy message to CDR bytes exactly as a DDS payload (no trailing slack)."""
    from rclpy.serialization import serialize_message
    data = serialize_message(msg)
    length = cdr_length(msg)
    if length is not None and length < len(data):
        data = data[:length]
    return data
