"""One line per documented difference of spec/errata.md (the wheel does not ship spec/)."""
ERRATA = {
    "E-1": "the paper's Eq. 2 backward index range is off by one; the official code (and the oracle) telescope to theta_j",
    "E-8": "official maxMSE divides 0/0 (NaN) when prediction equals target; the oracle returns the limit 0",
    "E-11": "the official sine positional embeddings are computed in float32; the oracle uses float64",
}
