"""Unit tests of what goes on a wire or into a file (protocols/): the frames, HIL messages, the MAVLink link,
the zenoh keys and payloads, the column log's format, the kinds."""
