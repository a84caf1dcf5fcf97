//! manipulability
