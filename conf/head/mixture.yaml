# A Gaussian mixture over the steering, K components, trained by negative log-likelihood
# (torch.distributions.MixtureSameFamily); gas and brake one sigmoid each, as the
# regression head's (MSE). over=action: a mixture over all three.
_target_: carbc.learning.codecs.MixtureCodec
components: 5
min_std: 0.02     # smallest standard deviation (the expert's actions are deterministic)
decode: mode      # mode (most likely component's mean) | sample | mean (the mixture's mean, like MSE)
logit_scale: 0.1  # mixing weights learn 10x slower than the components (keeps modes apart)
over: steer       # steer (gas and brake by sigmoid) | action (a mixture over steer, gas, brake)
pedals: mse       # the gas and brake loss with over=steer: mse (as regression) | bce (Bernoulli likelihood)
beta: 0.0         # beta-NLL: each sample's NLL weighted by the mixture's variance^beta (0: plain NLL; 1: MSE's gradient for the means)
pedal_weight: 500  # the gas and brake loss x this against the steering NLL, whose gradient grows as 1/std^2 (1: the pedals starve)
mean_weight: 0.0   # > 0: + this x the squared error of the mixture's mean (what decode=mean drives) beside the NLL
