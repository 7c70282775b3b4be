"""The remote operator console: a web page served by the edge process itself (off by default).

The loop publishes one `Snapshot` per frame to a `ConsoleBridge` and runs the operator's commands
through its own handler; the HTTP server never touches the serial link. Stdlib only, plus numpy and
OpenCV for the video; never torch.
"""
