"""The Zenoh API: the daemon's server, goal parsing, and the client library."""
