# The multilabel head as chosen on the validation seeds (2026-12-12): fine steering labels
# (|steer| >= 0.03 sets left/right), gentle steering values, full gas, and decoding by
# expectation (each label's value scaled by its probability), so the four sigmoids
# steer proportionally instead of bang-bang.
defaults: [multilabel]
steer_threshold: 0.03
steer: 0.25
gas: 1.0
decode: expectation
