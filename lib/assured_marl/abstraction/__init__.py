"""Stage 1, abstraction: the domain becomes an abstract MDP.

- :mod:`.prism` writes the PRISM text (modules, rewards, labels) and the paper's properties;
- :mod:`.model` builds it with Storm and answers questions about its states and choices.
"""
