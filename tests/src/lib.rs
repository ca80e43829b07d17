//! Integration tests of ftc-mas live in `tests/tests/`; this library holds their shared helpers.
