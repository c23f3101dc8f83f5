//! Sans-IO Tello SDK.
