"""What goes on a wire or into a file, shared by every process: addresses, the channel map, frames, the HIL
messages, the MAVLink link and its tlogs, zenoh keys and payloads, the column log's format, the shared kinds. It
imports nothing of the project; the plumbing beside it (``plumbing/``) is how the processes run."""
