"""The subject tablet: pairing a tablet to one session, its device cookie, its prompts and answers."""
