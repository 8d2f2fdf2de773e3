"""Analysis on the model: trim, linearisation, modes."""
