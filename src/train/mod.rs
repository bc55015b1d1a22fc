//! Losses, optimizer, densification and the training loop.
