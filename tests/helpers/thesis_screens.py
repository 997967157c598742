"""The preset thesis2009's screens as the forms use them (the texts live in the protocol, not in study.forms)."""

from stimuli.fusion.modes import read_protocol
from study import forms

SCREENS = read_protocol().screens
CONSENT = forms.consent_item(SCREENS)
PRE_TRAINING = forms.questionnaire_items(SCREENS, "pre_training")
FOLLOWUP = forms.questionnaire_items(SCREENS, "followup")
INSTRUCTION_PAGES = SCREENS.instruction_pages
#: Every instruction paragraph, the pages' in order (Appendix A).
INSTRUCTIONS = tuple(p for page in INSTRUCTION_PAGES for p in page)
