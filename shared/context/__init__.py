"""Context: class embeddings and the context grid built from detected boxes (paper section IV)."""
