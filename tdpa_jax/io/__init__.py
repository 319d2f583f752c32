"""Configuration models and loading (``config``), files (``storage``), figures (``plots``) and memory
checks (``sizes``). Import ``core`` only; no study kind is known here."""
