"""Examples of user code that lives outside the package (imported as ``examples.<module>`` from the repository root)."""
