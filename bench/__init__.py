"""coldpick bench: latency of the edge loop on the edge box's cores, against peers and across model variants."""
