"""Flight model, energy models, log readers and the diagnosis: no transport."""
