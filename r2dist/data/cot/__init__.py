"""Four-step chain-of-thought data: template teacher, validators, HTTP clients, builder."""
