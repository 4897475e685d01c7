"""The paper tankctl implements: cited wherever its equation numbers appear (docs, header, spec reference)."""

TITLE = "Passive Multi-Task Compliance Control with Strict Priority through Energy Tanks"
AUTHORS = "E. Tveter, B. K. Sæbø, C. Ott, K. Y. Pettersen and J. T. Gravdahl"
VENUE = "IEEE Robotics and Automation Letters, 2025, doi:10.1109/LRA.2025.3588045"
CITATION = f'{AUTHORS}, "{TITLE}", {VENUE}'
# ASCII, for C comments (some embedded toolchains reject non-ASCII source bytes)
CITATION_SHORT = "E. Tveter et al., IEEE Robotics and Automation Letters, 2025 (doi:10.1109/LRA.2025.3588045)"
