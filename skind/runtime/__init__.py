"""Running the loop: the daemon, its cycle and seams, the builder, timing and the status line.

Also real-time setup of the loop thread and systemd notification.
"""
