"""The grid studies: references, trained controllers and the guarantee on the swing plant."""
