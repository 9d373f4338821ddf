"""`gsdata release`: versioned, byte-reproducible archives of a dataset root with a signed SHA-256
manifest, a datasheet and a Croissant description; and, for users, verify and safe extract.

It reads only files the layout names (no stage's code), so it lives on the spine's floor."""
