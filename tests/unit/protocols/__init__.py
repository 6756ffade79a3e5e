"""Unit tests of what the processes agree on (protocols/): wire and file formats, the command lines' types,
the zenoh session and its security."""
