"""MAVLink I/O: the only package that knows MAVLink, frames and geodesy."""
