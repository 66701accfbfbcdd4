"""The MCAP run log. What the command-line options need of it stands here, so that reading
the options imports no MCAP, protobuf or NumPy."""

DEFAULT_CHUNK_SIZE = 256 * 1024  # uncompressed bytes; bounds what a crash can lose
