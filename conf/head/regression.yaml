# Regress (steer, gas, brake) with MSE; outputs squashed into the action bounds.
_target_: carbc.learning.codecs.RegressionCodec
