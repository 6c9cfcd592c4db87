"""Power analysis: how many subjects a protocol needs, by simulated studies on virtual cohorts."""
