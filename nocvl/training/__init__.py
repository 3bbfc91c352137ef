"""NocPlace training: generative knowledge transfer (day→night translation, ``translate``)
and inherited knowledge transfer fine-tuning (``train``, ``losses``, ``groups``)."""
