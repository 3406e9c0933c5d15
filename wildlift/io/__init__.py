"""Readers and writers of the formats WildLIFT exchanges: mask RLE, model output folders."""
