"""The product's light core: what a run of MAHF takes, importing neither numpy nor pymeshlab.

The command line, the pymeshlab filters and the web service all derive their options,
defaults and limits from :class:`mahf.params.RunParams`.
"""
