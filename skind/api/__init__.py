"""The Zenoh API: the daemon's server, its keys, session and payloads, goal parsing, clients."""
