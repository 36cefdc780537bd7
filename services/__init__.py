"""pssfarm's shared service layer: settings, job model, Redis queue, compositor, storage, CLI."""
