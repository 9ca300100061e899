"""Action tokenizers (FAST-style DCT+BPE, uniform binning) and action-interface diagnostics."""
