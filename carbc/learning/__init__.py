"""Learning: action codecs, networks, the loss, augmentation, the training buffer, policies and checkpoints."""
