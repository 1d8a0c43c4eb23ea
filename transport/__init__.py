"""Zenoh session, key expressions, msgpack wire schema, in-memory backend, link impairment."""
