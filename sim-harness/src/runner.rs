//! The I/O shell: opens the links, pumps bytes between them and the [`Sim`], paces the clock
//! (wall clock or as fast as possible) and writes the outputs.
