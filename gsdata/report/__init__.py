"""`gsdata report ROOT`: one static HTML page per root (plus a page per subject and per sequence)
built only from what the stages wrote under the layout: stage reports, pictures, metadata."""
