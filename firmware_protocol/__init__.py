"""The maru cradle serial protocol: packets, codec, streaming decoder, fake cradle. Bytes only."""
