"""Session recording to MCAP with Foxglove's well-known schemas, and reading recordings back."""
