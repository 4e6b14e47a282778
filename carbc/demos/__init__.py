"""Demonstrations: the store on disk, the course folder format, expert collection, driving sessions."""
