//! Network pieces of the visuomotor models beyond what `train` has (filled in by the models).
