"""The SPOTT GUI: spott-view's server and the page it serves (docs/view.md)."""
