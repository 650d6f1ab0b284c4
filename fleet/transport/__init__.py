"""Zenoh transport of the fleet: key space, versioned messages, sessions and chunked transfer."""
