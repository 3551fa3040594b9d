"""A trained model on a split: predictions and the paper's metrics (`.scoring`, `.metrics`), and the
pictures of its explanations (`.drawings`)."""
