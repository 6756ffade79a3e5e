"""Transport contracts shared by every process: addresses, channel map, frames, MAVLink links, zenoh keys."""
