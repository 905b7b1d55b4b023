"""Running the loop: daemon, builder, timing, real-time setup and systemd notification."""
