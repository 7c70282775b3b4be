"""The edge-box deployment: the systemd unit, udev rule, sysusers/tmpfiles entries and their installer."""
